"""Do chained timelines stand on the floor as single windows do? (issue 22)

    .venv/bin/python benchmarks/timeline_grounding.py                  # 8 seeds x 2 samples, three prompt lists
    .venv/bin/python benchmarks/timeline_grounding.py --seeds 2 --lists readme --json outputs/grounding.json

For every prompt list and seed (0 .. seeds-1), three cases with the default model and its sampling
defaults, ``--samples`` motions each:

* ``chained``: ``run_request(..., ground=False)``, the windows chained as sampled (before issue 22);
* ``grounded``: ``run_request(...)``, the default (``mdd_core.grounding``);
* ``single``: every non-jump prompt of the list as one window of its segment's length (at most 9.8 s),
  the same seed: what the model does without chaining.

Measured on the frames of every segment whose prompt is not a jump (a jump leaves the floor on
purpose), floor at y = 0 (HumanML3D's floor, ``physics_metrics``' default): ``floating_m`` (mean height
of the still lowest foot, ``physics.floating``), ``above_15cm`` (share of frames whose lowest foot is
above 0.15 m, the issue's figure), ``longest_s`` (the longest such run), ``off_floor`` (share of
segments with ``floating_m`` > 0.15 m) and penetration, skating and jitter. Means over seeds, samples
and segments; ``worst`` is the largest ``floating_m`` of one segment.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mdd_core.evaluation.physics import FOOT_JOINTS, physics_metrics  # noqa: E402
from mdd_core.pipeline import MDDPipeline  # noqa: E402
from mdd_core.request import GenerationRequest, check_segments  # noqa: E402
from mdd_core.timeline import LEAVES_FLOOR_M, run_request  # noqa: E402

LISTS = {
    "readme": [("a person walks forward", 10.0), ("a person jumps", 5.0), ("a person sits down", 15.0)],
    "errands": [("a person walks forward", 8.0), ("a person turns around", 4.0), ("a person walks forward", 8.0),
                ("a person sits down", 10.0)],
    "wave_jump_circle": [("a person waves with the right hand", 6.0), ("a person jumps", 4.0),
                         ("a person walks in a circle", 14.0)],
}
ABOVE_M = 0.15  # the threshold for a lowest foot off the floor


def is_jump(prompt: str) -> bool:
    return "jump" in prompt.lower() or "hop" in prompt.lower()


def clip_figures(joints: np.ndarray, fps: float) -> dict[str, float]:
    """The figures of one segment's frames (see the module docstring)."""
    m = physics_metrics(joints, fps)
    above = joints[:, FOOT_JOINTS, 1].min(axis=1) > ABOVE_M
    longest, run = 0, 0
    for a in above:
        run = run + 1 if a else 0
        longest = max(longest, run)
    return {"floating_m": m.floating_m, "floating_ratio": m.floating_ratio, "above_15cm": float(above.mean()),
            "longest_s": longest / fps, "off_floor": float(m.floating_m > LEAVES_FLOOR_M),
            "penetration_m": m.penetration_mean_m, "skating_ratio": m.skating_ratio, "jitter_m_s2": m.jitter_m_s2}


def summarise(rows: list[dict[str, float]]) -> dict[str, float]:
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out["worst_floating_m"] = max(r["floating_m"] for r in rows)
    out["longest_s"] = max(r["longest_s"] for r in rows)
    out["clips"] = len(rows)
    return out


def run_list(pipe: MDDPipeline, segments: list[tuple[str, float]], seeds: int, samples: int) -> dict:
    parts = check_segments(segments, pipe.fps)
    rows: dict[str, list[dict[str, float]]] = {"chained": [], "grounded": [], "single": []}
    seconds = {"chained": 0.0, "grounded": 0.0, "single": 0.0}
    for seed in range(seeds):
        for case, ground in (("chained", False), ("grounded", True)):
            start = time.perf_counter()
            request = GenerationRequest.from_segments(segments, limits=pipe.limits, samples=samples, seed=seed)
            out = run_request(pipe, request, ground=ground)
            seconds[case] += time.perf_counter() - start
            for j in out.joints:
                rows[case] += [clip_figures(j[s.start_frame:s.end_frame], pipe.fps) for s in parts
                               if not is_jump(s.prompt)]
        start = time.perf_counter()
        for s in parts:
            if not is_jump(s.prompt):
                single = pipe(s.prompt, frames=min(s.frames, pipe.max_frames), samples=samples, seed=seed)
                rows["single"] += [clip_figures(j, pipe.fps) for j in single.joints]
        seconds["single"] += time.perf_counter() - start
    return {case: {**summarise(r), "seconds": seconds[case]} for case, r in rows.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, default=None, help="pipeline folder (default: assets/default_model)")
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--samples", type=int, default=2)
    parser.add_argument("--lists", default=",".join(LISTS), help=f"comma list of {', '.join(LISTS)}")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.lists.split(",")) - set(LISTS))
    if unknown:
        parser.error(f"--lists: unknown {unknown}; choose from {sorted(LISTS)}")
    if args.threads:
        torch.set_num_threads(args.threads)
    pipe = MDDPipeline.from_pretrained(args.model)
    pipe.set_progress_bar_config(disable=True)
    results = {}
    keys = ("floating_m", "worst_floating_m", "floating_ratio", "above_15cm", "longest_s", "off_floor",
            "penetration_m", "skating_ratio", "jitter_m_s2")
    print(f"{args.seeds} seeds x {args.samples} samples, non-jump segments, floor y = 0")
    print(f"{'list':17} {'case':9} " + " ".join(f"{k:>16}" for k in keys) + f" {'clips':>5} {'time s':>7}")
    for name in args.lists.split(","):
        results[name] = run_list(pipe, LISTS[name], args.seeds, args.samples)
        for case, r in results[name].items():
            print(f"{name:17} {case:9} " + " ".join(f"{r[k]:16.3f}" for k in keys)
                  + f" {r['clips']:5d} {r['seconds']:7.1f}", flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"seeds": args.seeds, "samples": args.samples, "lists": LISTS,
                                         "results": results}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
