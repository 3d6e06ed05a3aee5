"""Run the tiny loop task in its own process (SIGKILL and DDP tests). Env: torchrun's variables."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch
from training_helpers import batch_fn, loop_config, make_loss_fn, tiny_vq

from mdd_core.io import save_tensors
from mdd_core.training import ddp
from mdd_core.training.loop import fit


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--ckpt-every", type=int, default=4)
    p.add_argument("--sleep", type=float, default=0.0)
    p.add_argument("--no-noise", action="store_true")
    p.add_argument("--resume", action="store_true")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    with ddp.session("cpu") as info:
        inner = batch_fn(global_batch=8, rank=info.rank, world=info.world_size)

        def get_batch(step):
            time.sleep(args.sleep)
            return inner(step)

        model = tiny_vq()
        cfg = loop_config(total_steps=args.steps, ckpt_every=args.ckpt_every, batch_size=8)
        result = fit(model, make_loss_fn(not args.no_noise), get_batch, cfg, args.out, info=info, resume=args.resume)
        save_tensors(Path(args.out) / f"final_rank{info.rank}.safetensors", model.state_dict())
        return 0 if result.step == args.steps else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
