"""``mdd convert``: published checkpoints -> this project's model folders (config.json + safetensors).

::

    mdd convert t2m-gpt-vq pretrained/VQVAE/net_last.pth --meta checkpoints/t2m/VQVAEV3_CB1024_CMT_H1024_NRES3/meta \
        --out models/t2m_gpt_vq
    mdd convert guo-evaluator checkpoints/t2m/text_mot_match/model/finest.tar \
        --meta checkpoints/t2m/Comp_v6_KLD01/meta --out models/evaluator_t2m

Both read the ``.pth``/``.tar`` with ``torch.load(weights_only=True)`` only: no pickle code runs.
The folder is written atomically; ``--out`` must not exist unless ``--overwrite``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mdd_core.errors import CheckpointError

KINDS = ("t2m-gpt-vq", "guo-evaluator")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("kind", choices=KINDS, help="t2m-gpt-vq: T2M-GPT's net_last.pth; guo-evaluator: finest.tar")
    p.add_argument("checkpoint", help="the published checkpoint file")
    p.add_argument("--meta", required=True, help="folder with mean.npy and std.npy (the checkpoint's meta/)")
    p.add_argument("--out", required=True, help="model folder to write (config.json + model.safetensors)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise CheckpointError(f"--out {out}: already exists (pass --overwrite to replace it)")
    if args.kind == "t2m-gpt-vq":
        from mdd_core.vq.convert import from_t2m_gpt

        model = from_t2m_gpt(args.checkpoint, args.meta)
        model.save_pretrained(out)
        c = model.config
        print(f"convert: T2M-GPT VQ-VAE ({c.input_dim}-D, {c.nb_code} codes x {c.code_dim}) -> {out}")
    else:
        from mdd_core.evaluation.evaluator import MotionTextEvaluator

        evaluator = MotionTextEvaluator.from_official(args.checkpoint, args.meta)
        evaluator.save_pretrained(out)
        print(f"convert: Guo et al.'s evaluator ({evaluator.config.dim_pose}-D) -> {out}")
    return 0
