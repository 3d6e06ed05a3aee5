"""Does a trained captioner read the frames? Its caption loss with each clip's own frames against
the loss with the frames of another clip (the same captions, the frames shuffled in the batch).

A captioner that ignores its visual prefix (a language model of the corpus' captions) scores the
same both ways, ratio 1.00; the more the caption depends on the motion, the higher the shuffled
loss. Run::

    .venv/bin/python benchmarks/captioner_grounding.py outputs/runs/cap_scratch/captioner \\
        --frames outputs/frames/cmu --dataset outputs/corpus/cmu [--pairs 256]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from mdd_core.captioner.data import CaptionPairs
from mdd_core.captioner.model import MotionCaptioner
from mdd_core.data.humanml3d import HumanML3DFolder


@torch.no_grad()
def grounding(model: MotionCaptioner, pairs: CaptionPairs, count: int, seed: int = 0, batch: int = 32
              ) -> tuple[float, float]:
    """Mean caption loss over ``count`` pairs with matched frames, and with frames rolled by one clip."""
    c = model.config
    order = np.random.default_rng(seed).permutation(len(pairs))[:count]
    matched, shuffled, n = [], [], 0
    for k in range(0, len(order), batch):
        frames, texts = pairs.batch(order[k : k + batch], c.image_mean, c.image_std)
        other = frames.roll(1, dims=0)  # each caption with the frames of the batch's previous clip
        same_clip = [pairs.pairs[int(a)][0] == pairs.pairs[int(b)][0]
                     for a, b in zip(order[k : k + batch], np.roll(order[k : k + batch], 1), strict=True)]
        if all(same_clip):
            continue
        matched.append(float(model.loss(frames, texts)) * len(texts))
        shuffled.append(float(model.loss(other, texts)) * len(texts))
        n += len(texts)
    return sum(matched) / n, sum(shuffled) / n


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("captioner", help="a captioner folder (caption-train's OUT/captioner)")
    p.add_argument("--frames", required=True)
    p.add_argument("--dataset", required=True)
    p.add_argument("--pairs", type=int, default=256)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    model = MotionCaptioner.from_pretrained(args.captioner).eval()
    c = model.config
    dataset = HumanML3DFolder(args.dataset)
    print(f"{args.captioner}: caption loss with own frames vs another clip's frames ({args.pairs} pairs)")
    for split in ("train", "val", "test"):
        if not dataset.has_split(split):
            continue
        pairs = CaptionPairs.load(args.frames, dataset, split, c.num_frames, c.image_size, c.crop)
        own, other = grounding(model, pairs, min(args.pairs, len(pairs)))
        print(f"  {split:5s}  own {own:.3f}  other {other:.3f}  ratio {other / own:.3f}")


if __name__ == "__main__":
    main()
