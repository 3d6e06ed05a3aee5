"""Seams of chained windows: joint speed and acceleration at each seam against the frames inside (issue 10).

    .venv/bin/python benchmarks/seams.py                       # assets/default_model, else a tiny random pipeline
    .venv/bin/python benchmarks/seams.py --model FOLDER --samples 4 --steps 100
    .venv/bin/python benchmarks/seams.py --vq outputs/runs/vq_default/checkpoints/step_00006000 \\
        --data outputs/corpus/cmu                              # adds the decoding check on real motion

Part 1, generation: the issue's 30 s timeline (walk 10 s, jump 5 s, sit down 15 s) with overlaps of
0, 2, 4 and 8 tokens, each decoded in one pass (``whole``) and per window with a cross-fade over the
overlap (``crossfade``). Per case, over all seams and samples: visible jumps (``physics.seam_statistics``),
the median and largest acceleration and speed ratios (seam value / inside 95th percentile), the
``near`` ratio (largest acceleration within +-1 token of a seam / 95th percentile of the frames farther
away: a pop that the convolutional decoder spreads over a few frames shows here), jitter (mean joint
acceleration) and the time. The pipeline is the default model when it exists; otherwise a tiny random
one, and then the numbers say nothing about smoothness (random weights), only that the code runs.

Part 2, decoding only (``--vq``, ``--data``): real test clips are tokenized by a trained VQ-VAE and cut
into windows of at most ``--window-tokens`` (20 tokens = 80 frames by default: corpus clips are at most
196 frames, and a short window gives each clip several seams; the tokens are the clip's own, so every
overlap is consistent); ``whole`` is then
the plain reconstruction and ``crossfade`` shows what decoding each window alone adds at the seams.
``real`` is the same statistic on the original motion at the same frames: the ratio of frames that are
no seam at all.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mdd_core.evaluation.physics import accelerations, jitter  # noqa: E402
from mdd_core.representation import features_to_joints  # noqa: E402
from mdd_core.request import GenerationRequest  # noqa: E402
from mdd_core.timeline import DECODE_MODES, decode_timeline, plan_windows, run_request, timeline_seams  # noqa: E402

DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "assets" / "default_model"
TIMELINE = [("a person walks forward", 10.0), ("a person jumps", 5.0), ("a person sits down", 15.0)]


def near_seam_ratios(joints: np.ndarray, seams: list[int], fps: float, radius: int = 4) -> list[float]:
    """Largest acceleration within ``radius`` frames of each seam / 95th percentile of the frames farther away."""
    acc = accelerations(joints, fps).max(axis=1)  # frame t + 1
    frames = np.arange(1, len(joints) - 1)
    near = np.zeros(len(frames), dtype=bool)
    for s in seams:
        near |= np.abs(frames - s) <= radius
    p95 = float(np.percentile(acc[~near], 95))
    return [float(acc[np.abs(frames - s) <= radius].max()) / p95 for s in seams]


def summarise(joints: np.ndarray, seams: list[int], fps: float) -> dict[str, float]:
    rows = timeline_seams(joints, seams, fps)
    stats = [s for row in rows for s in row]
    near = [r for j in joints for r in near_seam_ratios(j, seams, fps)]
    acc, speed = [s.acceleration_ratio for s in stats], [s.speed_ratio for s in stats]
    return {"seams": len(stats), "jumps": sum(s.jump for s in stats),
            "acc_med": statistics.median(acc), "acc_max": max(acc), "speed_med": statistics.median(speed),
            "speed_max": max(speed), "near_med": statistics.median(near), "near_max": max(near),
            "jitter": float(np.mean([jitter(j, fps) for j in joints]))}  # fmt: skip


def line(label: str, r: dict[str, float], extra: str = "") -> str:
    return (f"{label:<22} seams {r['seams']:>3}  jumps {r['jumps']:>3}  acc {r['acc_med']:5.2f}/{r['acc_max']:5.2f}  "
            f"speed {r['speed_med']:5.2f}/{r['speed_max']:5.2f}  near {r['near_med']:5.2f}/{r['near_max']:5.2f}  "
            f"jitter {r['jitter']:6.2f} m/s2{extra}")


def tiny_random_pipeline():
    """2 layers x 32, 16 codes, T = 10, the local MiniLM: the shape of tests/test_pipeline.py's."""
    from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig
    from mdd_core.diffusion.schedule import MaskReplaceSchedule
    from mdd_core.pipeline import MDDPipeline
    from mdd_core.text.hsa import HSAConfig, HSATextEncoder
    from mdd_core.vq.model import VQVAE, VQVAEConfig

    torch.manual_seed(0)
    vq = VQVAE(VQVAEConfig(width=32, code_dim=16, nb_code=16, depth=1))
    gen = torch.Generator().manual_seed(1)
    vq.set_normalization(torch.randn(263, generator=gen) * 0.1, torch.rand(263, generator=gen) + 0.5)
    torch.manual_seed(1)
    encoder = HSATextEncoder(HSAConfig(output_dim=32))
    torch.manual_seed(2)
    denoiser = Denoiser(DenoiserConfig(num_codes=16, num_layers=2, width=32, num_heads=4, condition_dim=32,
                                       num_timesteps=10))
    return MDDPipeline(vq, encoder, denoiser, MaskReplaceSchedule(num_codes=16, num_timesteps=10))


def generation(args: argparse.Namespace) -> None:
    from mdd_core.pipeline import MDDPipeline

    if (args.model / "model_index.json").is_file():
        pipe, what = MDDPipeline.from_pretrained(args.model, device=args.device), f"{args.model} (trained)"
    else:
        pipe = tiny_random_pipeline().to(args.device)
        what = (f"tiny random pipeline ({args.model} not found): random weights, so these numbers say nothing "
                "about smoothness")
    pipe.set_progress_bar_config(disable=True)
    steps = min(args.steps or pipe.sampling["steps"], pipe.schedule.num_timesteps)
    print(f"part 1, generation: {what}")
    print(f"timeline {' | '.join(f'{p}:{s:g}' for p, s in TIMELINE)}; {args.samples} samples, {steps} steps, "
          f"seed {args.seed}, device {args.device}")
    for overlap in args.overlaps:
        start = time.perf_counter()
        request = GenerationRequest.from_segments(TIMELINE, limits=pipe.limits, samples=args.samples, steps=steps,
                                                  seed=args.seed, overlap=overlap)
        out = run_request(pipe, request)
        elapsed = time.perf_counter() - start
        for mode in DECODE_MODES:
            features = out.features if mode == "whole" else decode_timeline(pipe.vq_vae, out.windows,
                                                                            out.window_tokens, mode)
            joints = features_to_joints(features, pipe.skeleton)
            extra = f"  {len(out.windows)} windows, {elapsed:.1f} s" if mode == "whole" else ""
            print(line(f"overlap {overlap} {mode}", summarise(joints, out.seam_frames, out.fps), extra))


def decoding(args: argparse.Namespace) -> None:
    from mdd_core.data.humanml3d import HumanML3DFolder
    from mdd_core.vq.model import VQVAE

    vq = VQVAE.from_pretrained(args.vq, device=args.device)
    data = HumanML3DFolder(args.data)
    clips = []
    for clip in data.ids("test"):
        features = data.load_motion(clip)
        if len(features) >= args.min_frames:
            clips.append(features[: len(features) // 4 * 4].astype(np.float32))
        if len(clips) == args.clips:
            break
    print(f"part 2, decoding real motion: VQ-VAE {args.vq}, {len(clips)} test clips of {args.data} "
          f"(>= {args.min_frames} frames)")
    fps = 20.0
    for overlap in args.overlaps:
        results: dict[str, list] = {"real": [], **{m: [] for m in DECODE_MODES}}
        for features in clips:
            x = vq.normalize(torch.from_numpy(features)[None].to(vq.mean.device))
            tokens = vq.encode(x).cpu()
            windows = plan_windows([tokens.shape[1]], overlap, max_tokens=args.window_tokens)
            window_tokens = [tokens[:, w.start_token:w.end_token] for w in windows]
            seams = [w.first_new_token * 4 for w in windows[1:]]
            if not seams:
                continue
            results["real"].append((features_to_joints(features)[None], seams))
            for mode in DECODE_MODES:
                decoded = decode_timeline(vq, windows, window_tokens, mode)
                results[mode].append((features_to_joints(decoded), seams))
        if not results["real"]:
            print(f"overlap {overlap}: no clip is longer than one window")
            continue
        for name, items in results.items():
            merged = [summarise(j, s, fps) for j, s in items]
            total = {k: float(np.median([m[k] for m in merged])) for k in merged[0]}
            total["seams"] = sum(m["seams"] for m in merged)
            total["jumps"] = sum(m["jumps"] for m in merged)
            print(line(f"overlap {overlap} {name}", total) + "  (medians over clips)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    parser.add_argument("--samples", type=int, default=4)
    parser.add_argument("--steps", type=int, default=None, help="default: the model's")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--overlaps", type=lambda s: [int(x) for x in s.split(",")], default=[0, 2, 4, 8])
    parser.add_argument("--vq", type=Path, default=None, help="a trained VQ-VAE folder (part 2)")
    parser.add_argument("--data", type=Path, default=None, help="a HumanML3D-layout dataset (part 2)")
    parser.add_argument("--clips", type=int, default=20)
    parser.add_argument("--min-frames", type=int, default=160)
    parser.add_argument("--window-tokens", type=int, default=20, help="part 2's window size in tokens")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    generation(args)
    if args.vq is not None:
        if args.data is None:
            parser.error("--vq needs --data")
        decoding(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
