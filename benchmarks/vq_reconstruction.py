"""Reconstruction error of a trained VQ-VAE on every split of a dataset.

    .venv/bin/python benchmarks/vq_reconstruction.py VQ_FOLDER DATASET_FOLDER

Whole clips, cropped to a multiple of 4 frames, encoded and decoded at their own length;
MPJPE in mm on joints recovered from the features, root-aligned (MoMask's definition) and
global (the root path accumulated from the decoded velocities).
"""

from __future__ import annotations

import argparse

import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.vq.model import VQVAE
from mdd_core.vq.validation import validation_metrics


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("vq", help="VQ-VAE folder (or a train-vq checkpoint folder)")
    parser.add_argument("dataset", help="dataset folder in HumanML3D layout")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    vq = VQVAE.from_pretrained(args.vq).eval()
    ds = HumanML3DFolder(args.dataset)
    print("| split | clips | MPJPE root-aligned (mm) | MPJPE global (mm) | codes used |")
    print("| --- | --- | --- | --- | --- |")
    for split in ("train", "val", "test"):
        clips = []
        for clip_id in ds.ids(split):
            motion = torch.from_numpy(ds.load_motion(clip_id))
            clips.append(vq.normalize(motion[: len(motion) // 4 * 4]))
        r = validation_metrics(vq, clips, ds.info.skeleton, torch.device("cpu"))
        print(f"| {split} | {len(clips)} | {r['val/mpjpe_mm']:.1f} | {r['val/mpjpe_global_mm']:.1f} | "
              f"{r['val/usage']:.1%} |")


if __name__ == "__main__":
    main()
