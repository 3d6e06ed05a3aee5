"""Seams of text edits on real mocap (issue 20): the borders between kept and generated frames, per blend margin.

    .venv/bin/python benchmarks/edit_seams.py                      # the default model, two CMU test takes
    .venv/bin/python benchmarks/edit_seams.py --margins 0,2,4,6,8,12 --seeds 4 --threads 1 --others

Each committed CMU take of ``tests/data/mocap`` long enough to edit has a middle range regenerated
(``mdd_core.editing.edit_motion``) from each prompt and seed, once per blend margin (the same seed
gives the same tokens, so only the blend differs). Per margin, over all borders (range start and
end) and samples: visible jumps (``physics.seam_statistics``), the median and largest acceleration
ratio at the border (its acceleration / the 95th percentile of the other frames), and the ``near``
ratio (largest acceleration within 4 frames of a border / the 95th percentile farther away: a pop
that the blend moves inside the edit shows here). ``input`` is the same statistic on the unedited
take at the same frames. ``--others`` adds in-betweens (each take into the other, 2 s) and
extensions (3 s) at the default margin.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from seams import near_seam_ratios  # noqa: E402

from mdd_core.editing import edit_motion, extend_motion, inbetween_motion, read_motion  # noqa: E402
from mdd_core.evaluation.physics import seam_statistics  # noqa: E402

TAKES = {  # take -> range (frames): a middle range with kept motion on both sides
    "tests/data/mocap/cmu/bvh_max/131_01.bvh.xz": (40, 100),
    "tests/data/mocap/cmu/93_06.amc": (40, 90),
}
PROMPTS = ("a person jumps", "a person walks forward", "a person waves with the right hand")


def summarise(rows: list[tuple[np.ndarray, list[int]]], fps: float) -> dict[str, float]:
    stats = [s for joints, borders in rows for s in seam_statistics(joints, borders, fps)]
    near = [r for joints, borders in rows for r in near_seam_ratios(joints, borders, fps)]
    acc = [s.acceleration_ratio for s in stats]
    return {"borders": len(stats), "jumps": sum(s.jump for s in stats), "acc_med": statistics.median(acc),
            "acc_max": max(acc), "near_med": statistics.median(near), "near_max": max(near)}


def line(label: str, r: dict[str, float]) -> str:
    return (f"{label:<12} borders {r['borders']:>3}  jumps {r['jumps']:>3}  acc {r['acc_med']:5.2f}/{r['acc_max']:5.2f}"
            f"  near {r['near_med']:5.2f}/{r['near_max']:5.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=None, help="pipeline folder (default: the embedded model)")
    parser.add_argument("--margins", type=lambda s: [int(x) for x in s.split(",")], default=[0, 2, 4, 8])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=None, help="default: the model's")
    parser.add_argument("--no-velocity", dest="velocity", action="store_false",
                        help="blend the offset alone, not the velocity difference")
    parser.add_argument("--others", action="store_true", help="also in-betweens and extensions (default margin)")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    from mdd_core.pipeline import MDDPipeline

    pipe = MDDPipeline.from_pretrained(args.model)
    pipe.set_progress_bar_config(disable=True)
    takes = {path: read_motion(ROOT / path) for path in TAKES}
    print(f"{len(takes)} takes x {len(PROMPTS)} prompts x {args.seeds} seeds, steps "
          f"{args.steps or pipe.sampling['steps']}, velocity matched: {args.velocity}")
    real = [(joints, list(TAKES[path])) for path, joints in takes.items()]
    print(line("input", summarise(real, pipe.fps)))
    for margin in args.margins:
        start, rows = time.perf_counter(), []
        for path, joints in takes.items():
            begin, end = TAKES[path]
            for prompt in PROMPTS:
                for seed in range(args.seeds):
                    out = edit_motion(pipe, joints, begin, end, prompt, seed=seed, steps=args.steps,
                                      blend_frames=margin, velocity=args.velocity)
                    rows += [(j, [begin, end]) for j in out.joints]
        print(line(f"margin {margin}", summarise(rows, pipe.fps)) + f"  {time.perf_counter() - start:.1f} s")
    if args.others:  # in-betweens (each take into the other, 2 s) and extensions (3 s), at the default margin
        (name_a, a), (name_b, b) = takes.items()
        for kind in ("inbetween", "extend"):
            start, rows = time.perf_counter(), []
            for prompt in PROMPTS:
                for seed in range(args.seeds):
                    if kind == "inbetween":
                        outs = [inbetween_motion(pipe, x, y, 40, prompt, seed=seed, steps=args.steps,
                                                 velocity=args.velocity)
                                for x, y in ((a, b), (b, a))]
                    else:
                        outs = [extend_motion(pipe, x, 60, prompt, seed=seed, steps=args.steps, velocity=args.velocity)
                                for x in (a, b)]
                    rows += [(j, out.seam_frames) for out in outs for j in out.joints]
            print(line(kind, summarise(rows, pipe.fps)) + f"  {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
