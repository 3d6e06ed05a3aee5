"""``mdd train``'s options: the dataclass a run is decided by and the flags that fill it (SPEC §10)."""

from __future__ import annotations

import argparse
import dataclasses

from mdd_core.config import ConfigBase
from mdd_core.diffusion.data import SPAN_RULES
from mdd_core.training.options import LoopOptions, add_loop_arguments, add_run_arguments, options_from_args


@dataclasses.dataclass
class MDDTrainOptions(ConfigBase, LoopOptions):
    """What ``mdd train``'s flags decide about the trained model (the flags' defaults are these)."""

    vq: str = ""  # the VQ-VAE folder the token caches were made with
    sources: tuple[str, ...] = ()  # "data=DIR,tokens=DIR[,weight=W][,drop=P]" each (--source)
    pipeline_out: str | None = None  # where the final pipeline goes (None: OUT/pipeline)
    denoiser_config: str = "default"  # 'default', 'paper' or a DenoiserConfig JSON
    text_config: str = "default"  # 'default', 'baseline' or an HSAConfig JSON
    text_backbone: str | None = None  # replaces the text backbone (a folder or package name)
    schedule_config: str | None = None  # a ScheduleConfig JSON (None: SPEC §6)
    steps: int = 10000  # optimiser steps incl. warm-up
    batch_size: int = 64  # global batch (split among processes)
    lr: float = 4.5e-4  # peak learning rate (authors: 4.5e-4)
    warmup: int = 1000  # warm-up steps (authors: 1000)
    milestones: tuple[int, ...] = ()  # main-phase steps of lr decay
    gamma: float = 0.5  # lr factor at each milestone (authors' plateau: 0.5)
    weight_decay: float = 4.5e-2
    grad_clip: float = 0.5
    ema_decay: float = 0.0  # EMA of the weights, used for sampling (0 = off)
    spans: str = "t2m-gpt"  # sub-span caption rule (SPAN_RULES)
    token_aug: bool = False  # drop one token at head or tail with prob 1/3 (DEV)
    val_every: int = 1000
    val_items: int = 256  # val items per validation (in order)
    select: str = ""  # "val_loss": the pipeline of the step with the lowest validation loss ("" = the last step)
    ckpt_every: int = 1000
    log_every: int = 50
    text_batch: int = 64  # captions per backbone batch when caching
    seed: int = 0

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> MDDTrainOptions:
        """The options of parsed :func:`add_arguments` flags."""
        return options_from_args(cls, args, sources=tuple(args.source))


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = MDDTrainOptions()
    p.add_argument("--vq", required=True, help="the VQ-VAE folder the token caches were made with")
    p.add_argument("--source", action="append", required=True, metavar="data=DIR,tokens=DIR[,weight=W][,drop=P]",
                   help="a dataset folder and its token cache; repeat for several (weight: mixing weight, "
                        "default 1; drop: caption-drop probability, default 0.05 curated / 0.95 automatic)")
    p.add_argument("--out", required=True, help="run folder: checkpoints/, metrics.jsonl, text cache, pipeline/")
    p.add_argument("--pipeline-out", default=d.pipeline_out,
                   help="where the final pipeline goes (default OUT/pipeline)")
    p.add_argument("--denoiser-config", default=d.denoiser_config, help="'default', 'paper' or a DenoiserConfig JSON")
    p.add_argument("--text-config", default=d.text_config, help="'default', 'baseline' or an HSAConfig JSON")
    p.add_argument("--text-backbone", default=d.text_backbone,
                   help="replace the text backbone (a folder or package name)")
    p.add_argument("--schedule-config", default=d.schedule_config, help="a ScheduleConfig JSON (default: SPEC §6)")
    p.add_argument("--steps", type=int, default=d.steps, help="optimiser steps incl. warm-up")
    p.add_argument("--batch-size", type=int, default=d.batch_size, help="global batch (split among processes)")
    p.add_argument("--lr", type=float, default=d.lr, help="peak learning rate (authors: 4.5e-4)")
    p.add_argument("--warmup", type=int, default=d.warmup, help="warm-up steps (authors: 1000)")
    p.add_argument("--milestones", type=int, nargs="*", default=list(d.milestones),
                   help="main-phase steps of lr decay")
    p.add_argument("--gamma", type=float, default=d.gamma, help="lr factor at each milestone (authors' plateau: 0.5)")
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--grad-clip", type=float, default=d.grad_clip)
    p.add_argument("--ema-decay", type=float, default=d.ema_decay,
                   help="EMA of the weights, used for sampling (0 = off)")
    p.add_argument("--spans", choices=SPAN_RULES, default=d.spans,
                   help="sub-span captions: t2m-gpt keeps every non-empty span (T2M-GPT's token training); "
                        "min-length drops spans shorter than the shortest clip (10 tokens on SMPL-22)")
    p.add_argument("--select", choices=("", "val_loss"), default=d.select,
                   help="val_loss: write the pipeline of the validated step with the lowest validation loss "
                        "(OUT/best), not of the last step")
    p.add_argument("--token-aug", action="store_true", help="drop one token at head or tail with prob 1/3 (DEV)")
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--val-items", type=int, default=d.val_items, help="val items per validation (in order)")
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--text-batch", type=int, default=d.text_batch, help="captions per backbone batch when caching")
    p.add_argument("--seed", type=int, default=d.seed)
    add_run_arguments(p)
    add_loop_arguments(p)
