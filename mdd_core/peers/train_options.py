"""``mdd train-peer``'s options: the dataclass a run is decided by and the flags that fill it (as ``mdd train``'s)."""

from __future__ import annotations

import argparse
import dataclasses

from mdd_core.config import ConfigBase
from mdd_core.diffusion.data import SPAN_RULES
from mdd_core.training.options import LoopOptions, add_loop_arguments, add_run_arguments, options_from_args

KINDS = ("ar", "masked")


@dataclasses.dataclass
class PeerTrainOptions(ConfigBase, LoopOptions):
    """What ``mdd train-peer``'s flags decide (the flags' defaults are these)."""

    kind: str = "ar"  # "ar" (T2M-GPT-style) or "masked" (MoMask-style)
    vq: str = ""
    sources: tuple[str, ...] = ()
    pipeline_out: str | None = None
    peer_config: str = "default"  # 'default' (the default denoiser's size) or an ARConfig / MaskedConfig JSON
    text_config: str = "default"
    text_backbone: str | None = None
    caption_drop: float | None = None  # None: AR as mdd train's sources, masked 0.1 (sources without drop=)
    steps: int = 10000
    batch_size: int = 64
    lr: float = 2e-4
    warmup: int = 1000
    milestones: tuple[int, ...] = ()
    gamma: float = 0.5
    weight_decay: float = 4.5e-2
    grad_clip: float = 0.5
    ema_decay: float = 0.0
    spans: str = "t2m-gpt"
    token_aug: bool = False
    val_every: int = 1000
    val_items: int = 256
    select: str = ""  # "val_loss": the pipeline of the validated step with the lowest validation loss
    ckpt_every: int = 1000
    log_every: int = 50
    text_batch: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        checks = [(self.kind in KINDS, f"--kind must be one of {', '.join(KINDS)}, got {self.kind!r}"),
                  (self.steps >= 1, f"--steps must be at least 1, got {self.steps}"),
                  (self.batch_size >= 1, f"--batch-size must be at least 1, got {self.batch_size}"),
                  (self.lr > 0, f"--lr must be positive, got {self.lr}"),
                  (self.warmup >= 0, f"--warmup must be >= 0, got {self.warmup}"),
                  (self.caption_drop is None or 0.0 <= self.caption_drop <= 1.0,
                   f"--caption-drop must lie in 0..1, got {self.caption_drop}"),
                  (self.spans in SPAN_RULES, f"--spans must be one of {SPAN_RULES}"),
                  (min(self.val_every, self.val_items) >= 0 and min(self.ckpt_every, self.log_every) >= 1,
                   "--val-every/--val-items must be >= 0, --ckpt-every/--log-every >= 1")]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> PeerTrainOptions:
        return options_from_args(cls, args, sources=tuple(args.source))


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = PeerTrainOptions()
    p.add_argument("--kind", choices=tuple(KINDS), required=True,
                   help="ar: T2M-GPT-style causal transformer; masked: MoMask-style masked transformer (base layer)")
    p.add_argument("--vq", required=True, help="the VQ-VAE folder the token caches were made with")
    p.add_argument("--source", action="append", required=True, metavar="data=DIR,tokens=DIR[,weight=W][,drop=P]",
                   help="a dataset folder and its token cache, as mdd train; repeat for several")
    p.add_argument("--out", required=True, help="run folder: checkpoints/, metrics.jsonl, text cache, pipeline/")
    p.add_argument("--pipeline-out", default=d.pipeline_out,
                   help="where the final pipeline goes (default OUT/pipeline)")
    p.add_argument("--peer-config", default=d.peer_config,
                   help="'default' (the default denoiser's 4 x 192) or an ARConfig / MaskedConfig JSON")
    p.add_argument("--text-config", default=d.text_config, help="'default', 'baseline' or an HSAConfig JSON")
    p.add_argument("--text-backbone", default=d.text_backbone, help="replace the text backbone (a folder or package)")
    p.add_argument("--caption-drop", type=float, default=d.caption_drop,
                   help="caption-drop probability of every source (default: ar as mdd train, masked 0.1)")
    p.add_argument("--steps", type=int, default=d.steps, help="optimiser steps incl. warm-up")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="global batch (split among processes)")
    p.add_argument("--lr", type=float, default=d.lr, help="peak learning rate (T2M-GPT 1e-4, MoMask 2e-4)")
    p.add_argument("--warmup", type=int, default=d.warmup, help="warm-up steps")
    p.add_argument("--milestones", type=int, nargs="*", default=list(d.milestones), help="main-phase steps of lr decay")
    p.add_argument("--gamma", type=float, default=d.gamma, help="lr factor at each milestone")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--grad-clip", type=float, default=d.grad_clip)
    p.add_argument("--ema-decay", type=float, default=d.ema_decay,
                   help="EMA of the weights, used for sampling (0 = off)")
    p.add_argument("--spans", choices=SPAN_RULES, default=d.spans, help="sub-span captions (as mdd train)")
    p.add_argument("--token-aug", action="store_true", help="drop one token at head or tail with prob 1/3")
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--select", choices=("", "val_loss"), default=d.select,
                   help="val_loss: write the pipeline of the validated step with the lowest validation loss")
    p.add_argument("--val-items", type=int, default=d.val_items, help="val items per validation (in order)")
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--text-batch", type=int, default=d.text_batch, help="captions per backbone batch when caching")
    p.add_argument("--seed", type=int, default=d.seed)
    add_run_arguments(p)
    add_loop_arguments(p)
