"""How the guidance scale changes the distribution of samples (issue 4's check).

    .venv/bin/python benchmarks/guidance_spread.py [--model DIR] [--samples 16] [--steps 100]

For a few prompts, draws the same number of samples at each guidance scale with the same seeds
and prints (a) the spread: mean pairwise distance between samples of one prompt (root-aligned
joints, metres, averaged over frames and joints), and (b) the share of samples whose recovered
root moves at walking speed or more, a coarse text-following signal for locomotion prompts.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch

from mdd_core.pipeline import MDDPipeline

PROMPTS = ("a person walks forward", "a person jumps in place", "a person waves with the right hand")


def spread(joints: np.ndarray) -> float:
    local = joints - joints[:, :, :1]  # root-aligned
    pairs = list(itertools.combinations(range(len(local)), 2))
    return float(np.mean([np.linalg.norm(local[a] - local[b], axis=-1).mean() for a, b in pairs]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="pipeline folder (default: the embedded model)")
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--scales", default="0,1,3")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    pipe = MDDPipeline.from_pretrained(args.model)
    pipe.set_progress_bar_config(disable=True)
    scales = [float(s) for s in args.scales.split(",")]
    print("| prompt | " + " | ".join(f"spread s={s:g} (m)" for s in scales) + " | "
          + " | ".join(f"moving s={s:g}" for s in scales) + " |")
    print("|---" * (1 + 2 * len(scales)) + "|")
    for prompt in PROMPTS:
        spreads, moving = [], []
        for s in scales:
            out = pipe(prompt, 120, samples=args.samples, scale=s, steps=args.steps, seed=0)
            spreads.append(spread(out.joints))
            speed = np.linalg.norm(out.joints[:, -1, 0, [0, 2]] - out.joints[:, 0, 0, [0, 2]], axis=-1) / 6.0
            moving.append(float((speed > 0.5).mean()))
        print(f"| {prompt} | " + " | ".join(f"{v:.3f}" for v in spreads) + " | "
              + " | ".join(f"{v:.2f}" for v in moving) + " |")


if __name__ == "__main__":
    main()
