"""``mdd train-vq``'s options: the dataclass a run is decided by and the flags that fill it."""

from __future__ import annotations

import argparse
import dataclasses

from mdd_core.config import ConfigBase
from mdd_core.training.options import LoopOptions, add_loop_arguments, add_run_arguments, options_from_args


@dataclasses.dataclass
class VQTrainOptions(ConfigBase, LoopOptions):
    """What ``mdd train-vq``'s flags decide about the trained VQ-VAE (the flags' defaults are these)."""

    data: str = ""  # dataset folder in HumanML3D layout
    config: str = "default"  # 'default', 'paper' or a VQVAEConfig config.json
    init: str = ""  # a VQ-VAE folder whose weights (and config) start the run; its normalisation is replaced
    steps: int = 300999  # optimiser steps incl. warm-up (T2M-GPT: 999+300000)
    batch_size: int = 256  # global batch (split among processes)
    window: int = 64  # training window in frames
    lr: float = 2e-4
    warmup: int = 1000  # T2M-GPT's --warm-up-iter
    milestones: tuple[int, ...] = (200000,)  # main-phase steps of lr decay
    gamma: float = 0.05
    commit: float = 0.02  # commitment loss weight
    positions_weight: float = 0.5  # T2M-GPT's 'velocity' (RIC positions) loss
    ema_decay: float = 0.0  # EMA of the weights (0 = off, as T2M-GPT)
    val_every: int = 1000
    val_clips: int = 256  # val clips reconstructed per validation (0 = all)
    ckpt_every: int = 1000
    log_every: int = 50
    seed: int = 0

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> VQTrainOptions:
        """The options of parsed :func:`add_arguments` flags."""
        return options_from_args(cls, args)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = VQTrainOptions()
    p.add_argument("--data", required=True, help="dataset folder in HumanML3D layout")
    p.add_argument("--out", required=True, help="run folder: checkpoints/, metrics.jsonl, model/")
    p.add_argument("--config", default=d.config, help="'default', 'paper' or a VQVAEConfig config.json")
    p.add_argument("--init", default=d.init,
                   help="start from a trained VQ-VAE folder (its config; the dataset's Mean/Std replace its own)")
    p.add_argument("--steps", type=int, default=d.steps, help="optimiser steps incl. warm-up (T2M-GPT: 999+300000)")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="global batch (split among processes)")
    p.add_argument("--window", type=int, default=d.window, help="training window in frames")
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--warmup", type=int, default=d.warmup, help="T2M-GPT's --warm-up-iter")
    p.add_argument("--milestones", type=int, nargs="*", default=list(d.milestones),
                   help="main-phase steps of lr decay")
    p.add_argument("--gamma", type=float, default=d.gamma)
    p.add_argument("--commit", type=float, default=d.commit, help="commitment loss weight")
    p.add_argument("--positions-weight", type=float, default=d.positions_weight,
                   help="T2M-GPT's 'velocity' (RIC positions) loss")
    p.add_argument("--ema-decay", type=float, default=d.ema_decay, help="EMA of the weights (0 = off, as T2M-GPT)")
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--val-clips", type=int, default=d.val_clips,
                   help="val clips reconstructed per validation (0 = all)")
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--seed", type=int, default=d.seed)
    add_run_arguments(p)
    add_loop_arguments(p)
