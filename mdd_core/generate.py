"""``mdd generate``: text to motion with a pipeline folder (default: the embedded model in ``assets/``).

    mdd generate "a person walks forward and waves" --length 6 --samples 4 --scale 2.5 --seed 0 --out out/

writes, per sample ``i``, ``sample_{i:02d}.npy`` (joints (T, 22, 3), metres, Y up) and
``sample_{i:02d}.bvh``, plus ``preview.gif`` (all samples side by side; ``mp4`` needs ffmpeg),
``preview.png`` (a filmstrip) and ``generation.json`` (prompt, settings, seed, files, tokens).
Every file is written to a temporary name and renamed. Arguments are checked before the model
loads; errors are one line on stderr with exit code 2 (``mdd_core.cli``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from mdd_core.config import atomic_write_text
from mdd_core.errors import CheckpointError

DEFAULT_MODEL = Path(__file__).resolve().parent.parent / "assets" / "default_model"
FORMATS = ("npy", "bvh", "gif", "mp4", "png")
DEFAULT_FORMATS = "npy,bvh,gif"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("prompt_text", nargs="?", metavar="PROMPT", help="what the person does, in English")
    parser.add_argument("--prompt", help="the same as PROMPT")
    parser.add_argument("--model", type=Path, default=DEFAULT_MODEL, help="pipeline folder (default: %(default)s)")
    length = parser.add_mutually_exclusive_group()
    length.add_argument("--length", type=float, default=None, help="seconds, 2.0..9.8 at 20 fps (default: 6.0)")
    length.add_argument("--frames", type=int, default=None, help="frames instead: 40..196, a multiple of 4")
    parser.add_argument("--samples", type=int, default=1, help="number of samples, 1..64 (default: %(default)s)")
    parser.add_argument("--scale", type=float, default=None, help="guidance scale s of eq. 8 (default: the model's)")
    parser.add_argument("--steps", type=int, default=None, help="sampling steps 1..T (default: the model's, 100)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    parser.add_argument("--guidance", choices=("probability", "log"), default=None,
                        help="guidance rule: the paper's (probability) or VQ-Diffusion's (log)")
    parser.add_argument("--out", type=Path, default=Path("outputs/generate"), help="output folder")
    parser.add_argument("--format", default=DEFAULT_FORMATS, help=f"comma list of {', '.join(FORMATS)} "
                                                                  "(default: %(default)s)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _formats(text: str) -> list[str]:
    chosen = [f.strip().lower().lstrip(".") for f in text.split(",") if f.strip()]
    unknown = [f for f in chosen if f not in FORMATS]
    if not chosen or unknown:
        raise ValueError(f"--format {text!r}: choose from {', '.join(FORMATS)} (comma-separated)")
    return list(dict.fromkeys(chosen))


def _check_arguments(args: argparse.Namespace) -> tuple[str, list[str]]:
    """Everything that can be checked without the model, with the flags' names (lengths need its fps)."""
    from mdd_core import pipeline as P

    if args.prompt is not None and args.prompt_text is not None:
        raise ValueError("give the prompt once: either PROMPT or --prompt")
    prompt = args.prompt if args.prompt is not None else args.prompt_text
    if prompt is None:
        raise ValueError("give a prompt, e.g. mdd generate \"a person walks forward\"")
    prompt = P.check_prompts(prompt, name="--prompt")[0]
    if args.length is not None and not (math.isfinite(args.length) and args.length > 0):
        raise ValueError(f"--length must be a positive number of seconds, got {args.length}")
    P.check_samples(args.samples, name="--samples")
    if args.scale is not None:
        P.check_scale(args.scale, name="--scale")
    if args.steps is not None and (args.steps < 1):
        raise ValueError(f"--steps must be a whole number >= 1, got {args.steps}")
    P.check_seed(args.seed, name="--seed")
    return prompt, _formats(args.format)


def _frames(args: argparse.Namespace, pipe) -> int:
    """--frames or --length (seconds, default 6) as frames this model generates."""
    from mdd_core import pipeline as P

    limits = {"min_frames": pipe.min_frames, "max_frames": pipe.max_frames, "frames_per_token": pipe.frames_per_token}
    if args.frames is not None:
        return P.check_length(args.frames, name="--frames", **limits)
    seconds = 6.0 if args.length is None else args.length
    try:
        return P.frames_from_seconds(seconds, pipe.fps, name="--length", **limits)
    except ValueError as exc:
        hint = f" (for {int(seconds)} frames use --frames {int(seconds)})" if float(seconds).is_integer() else ""
        raise ValueError(f"{exc}{hint}") from None


def _save_npy(path: Path, array: np.ndarray) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".npy", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.save(f, array)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_outputs(out, folder: Path, formats: list[str], prompt: str) -> list[Path]:
    """Write the requested files for an ``MDDOutput``; returns their paths."""
    from mdd_core.export.bvh import write_bvh
    from mdd_core.export.preview import save_filmstrip, save_preview

    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    motions = [out.motion(i)[1] for i in range(len(out))]
    for i, joints in enumerate(motions):
        if "npy" in formats:
            path = folder / f"sample_{i:02d}.npy"
            _save_npy(path, joints.astype(np.float32))
            written.append(path)
        if "bvh" in formats:
            written.append(write_bvh(folder / f"sample_{i:02d}.bvh", joints, out.fps).path)
    titles = [f"{prompt} [{i}]" for i in range(len(motions))]
    for fmt in ("gif", "mp4"):
        if fmt in formats:
            written.append(save_preview(folder / f"preview.{fmt}", motions, titles, fps=out.fps))
    if "png" in formats:
        written.append(save_filmstrip(folder / "preview.png", motions, titles, fps=out.fps))
    return written


def run(args: argparse.Namespace) -> int:
    prompt, formats = _check_arguments(args)
    model = Path(args.model)
    index = model / "model_index.json"
    if not index.is_file():
        if model.resolve() == Path(DEFAULT_MODEL).resolve():
            raise CheckpointError(
                f"{index}: the embedded default model has not been trained yet, so there is nothing to "
                "generate with (train one with mdd train, or pass --model FOLDER)"
            )
        raise CheckpointError(f"{index}: not a pipeline folder (model_index.json missing)")
    from mdd_core.pipeline import MDDPipeline

    pipe = MDDPipeline.from_pretrained(model, device=args.device)
    pipe.set_progress_bar_config(disable=args.quiet)
    steps = args.steps
    if steps is not None and steps > pipe.schedule.num_timesteps:
        raise ValueError(f"--steps must be 1..{pipe.schedule.num_timesteps} for this model, got {steps}")
    frames = _frames(args, pipe)
    out = pipe(prompt, frames, samples=args.samples, scale=args.scale, steps=steps, seed=args.seed,
               guidance=args.guidance)
    files = write_outputs(out, Path(args.out), formats, prompt)
    record = {
        "prompt": prompt, "model": str(model), "frames": int(out.lengths[0]), "fps": out.fps,
        "seconds": float(out.lengths[0] / out.fps), "samples": args.samples,
        "scale": pipe.sampling["scale"] if args.scale is None else args.scale,
        "steps": pipe.sampling["steps"] if steps is None else steps,
        "guidance": pipe.sampling["guidance"] if args.guidance is None else args.guidance,
        "seed": out.seed, "files": [p.name for p in files], "tokens": out.tokens.tolist(),
        "training_data": pipe.training_data,
    }
    atomic_write_text(Path(args.out) / "generation.json", json.dumps(record, indent=1) + "\n")
    print(f"generate: {args.samples} sample(s) of {record['frames']} frames ({record['seconds']:g} s) -> {args.out} "
          f"({', '.join(p.name for p in files[:4])}{', ...' if len(files) > 4 else ''})")
    return 0
