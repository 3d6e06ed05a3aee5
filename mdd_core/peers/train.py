"""``mdd train-peer``: train an AR (T2M-GPT-style) or masked (MoMask-style) peer on MDD's token caches.

    mdd train-peer --kind ar --vq runs/vq/model --source data=datasets/cmu,tokens=runs/cmu_tokens --out runs/ar
    mdd train-peer --kind masked --vq VQ --source data=CMU,tokens=CMU_TOK --out runs/masked --steps 20000

Everything but the model is ``mdd train``'s: the same ``--source`` parsing and token sources
(``token_sources``), the run's cache of the frozen text backbone (``text_cache``), the mixed batches
(``MixedTokenData``, a pure function of seed and step), the shared loop (``fit``: AdamW, warm-up then
step decay, clipping, EMA, checkpoints, exact resume) and the same flags where they apply. What is
trained: the peer and its own HSA head (``PeerTrainModule``). Caption drop: the AR peer keeps MDD's
per-source defaults (0.05 curated, 0.95 automatic; guidance is optional for it), the masked peer uses
MoMask's 10 % on every source without a ``drop=`` of its own; ``--caption-drop`` sets it for all.
AdamW betas (0.9, 0.99) as both papers. The run ends by writing ``OUT/pipeline`` (``PeerPipeline``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mdd_core.config import ConfigBase
from mdd_core.diffusion.data import SPAN_RULES, MixedTokenData, Source, TokenBatch, parse_source, training_data_record
from mdd_core.diffusion.train_data import text_cache, token_sources
from mdd_core.diffusion.train_module import text_config
from mdd_core.peers.ar import ARConfig
from mdd_core.peers.masked import MaskedConfig
from mdd_core.peers.pipeline import KINDS, PEER_CLASSES, PeerPipeline
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSAConfig, HSAHead, HSATextEncoder
from mdd_core.training import checkpoint as ckpt
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import LoopOptions, add_loop_arguments, loop_options, options_from_args
from mdd_core.vq.model import VQVAE

CONFIG_CLASSES: dict[str, type] = {"ar": ARConfig, "masked": MaskedConfig}
MASKED_CAPTION_DROP = 0.1  # MoMask's condition drop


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


@dataclasses.dataclass
class PeerTrainConfig(ConfigBase):
    """What the trained module is made of (the checkpoints' ``config.json``)."""

    kind: str
    peer: dict
    text_encoder: dict
    encoder_dim: int


class PeerTrainModule(nn.Module):
    """The peer's HSA head + the peer as one module; ``forward`` returns the batch's loss and metrics."""

    def __init__(self, config: PeerTrainConfig) -> None:
        super().__init__()
        self.config = config
        hsa = HSAConfig.from_dict(config.text_encoder, "text_encoder config")
        self.head = HSAHead(config.encoder_dim, len(hsa.layers), hsa.output_dim)
        self.peer = PEER_CLASSES[config.kind](CONFIG_CLASSES[config.kind].from_dict(config.peer, "peer config"))

    def forward(self, tokens: torch.Tensor, lengths: torch.Tensor, states: torch.Tensor, mask: torch.Tensor,
                drop: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict]:
        text = self.head(states, mask, drop=drop)
        return self.peer.loss(tokens, lengths, self.peer.precompute_text(text.states, text.mask), generator=generator)


def peer_config(kind: str, spec: str, num_codes: int, condition_dim: int) -> ARConfig | MaskedConfig:
    """``--peer-config``: 'default' (the default denoiser's 4 x 192, 4 heads) shaped to the codes and text,
    or a JSON that must fit them."""
    cls = CONFIG_CLASSES[kind]
    if spec == "default":
        return cls(num_codes=num_codes, condition_dim=condition_dim)
    cfg = cls.load(spec)
    if cfg.num_codes != num_codes or cfg.condition_dim != condition_dim:
        raise ValueError(f"--peer-config {spec}: num_codes {cfg.num_codes} / condition_dim {cfg.condition_dim} must "
                         f"match the VQ-VAE's {num_codes} codes and the text encoder's {condition_dim}")
    return cfg


@dataclasses.dataclass
class PeerTrainer:
    """Everything ``fit`` needs, built by :func:`prepare` (tests drive it directly)."""

    options: PeerTrainOptions
    module: PeerTrainModule
    data: MixedTokenData
    sources: list[Source]
    text_config: HSAConfig
    encoder: HSATextEncoder | None
    vq: VQVAE
    loop: LoopConfig
    info: ddp.DistInfo
    val_batches: list[TokenBatch]

    def get_batch(self, step: int) -> TokenBatch:
        return self.data.batch(step, self.info.rank, self.info.world_size)

    def loss_fn(self, model: nn.Module, batch: TokenBatch) -> tuple[torch.Tensor, dict[str, Any]]:
        loss, metrics = model(batch.tokens, batch.lengths, batch.text_states, batch.text_mask, batch.drop)
        return loss, {**metrics, "caption_drop": batch.drop.float().mean()}

    @torch.no_grad()
    def validate(self, model: nn.Module, step: int = 0) -> dict[str, float]:
        """Loss and accuracy on the fixed val batches (masking and corruption from a fixed generator)."""
        gen = torch.Generator().manual_seed(self.options.seed + 99)
        was_training = model.training
        model.eval()
        total, acc, n = 0.0, 0.0, 0
        for batch in self.val_batches:
            batch = batch.to(self.info.device)
            loss, metrics = model(batch.tokens, batch.lengths, batch.text_states, batch.text_mask, batch.drop,
                                  generator=gen)
            total, acc, n = total + float(loss), acc + float(metrics["acc"]), n + 1
        model.train(was_training)
        return {"val_loss": total / max(n, 1), "val_acc": acc / max(n, 1)}

    def fit(self, out: Path, *, resume: bool = False, stop_after: int | None = None, resume_intact: bool = False,
            allow_changes: bool = False) -> FitResult:
        return fit(self.module, self.loss_fn, self.get_batch, self.loop, out, info=self.info,
                   validate=self.validate if self.val_batches else None, resume=resume, stop_after=stop_after,
                   resume_intact=resume_intact, allow_changes=allow_changes)

    def pipeline(self, weights: dict[str, torch.Tensor] | None = None) -> PeerPipeline:
        module = self.module
        if weights is not None:
            module = copy.deepcopy(self.module)
            module.load_state_dict(weights)
        if self.encoder is None:
            self.encoder = HSATextEncoder(self.text_config)
        self.encoder.head.load_state_dict(module.head.state_dict())
        peer = type(module.peer)(module.peer.config)
        peer.load_state_dict(module.peer.state_dict())
        first = self.sources[0].info
        return PeerPipeline(self.vq, self.encoder, peer.cpu(), skeleton=first.skeleton, fps=first.fps,
                            training_data=training_data_record(self.sources))


def prepare(opts: PeerTrainOptions, out: str | Path, info: ddp.DistInfo | None = None, *,
            encoder: HSATextEncoder | None = None, progress: bool = True) -> PeerTrainer:
    """Load the VQ-VAE, the sources and (if the run's text cache must be built) the text backbone; build
    the module, the data and the loop config."""
    info = info or ddp.DistInfo()
    vq = VQVAE.from_pretrained(opts.vq)
    sources, skeleton = token_sources(opts.sources, vq, opts.spans)
    given_drop = [s.caption_drop for s in (parse_source(x) for x in opts.sources)]
    for source, spec_drop in zip(sources, given_drop, strict=True):
        if opts.caption_drop is not None:
            source.caption_drop = opts.caption_drop
        elif opts.kind == "masked" and spec_drop is None:
            source.caption_drop = MASKED_CAPTION_DROP
    if opts.batch_size % info.world_size:
        raise ValueError(f"--batch-size {opts.batch_size} does not divide among {info.world_size} processes")
    text = text_config(opts.text_config, opts.text_backbone)
    if encoder is not None and encoder.config != text:
        raise ValueError(f"the given text encoder has config {encoder.config}, the run asks for {text}")
    cache, encoder = text_cache(sources, text, out, info, encoder=encoder, text_batch=opts.text_batch)
    cfg = peer_config(opts.kind, opts.peer_config, vq.config.nb_code, text.output_dim)
    config = PeerTrainConfig(kind=opts.kind, peer=cfg.to_dict(), text_encoder=text.to_dict(),
                             encoder_dim=cache.encoder_dim)
    torch.manual_seed(opts.seed)
    module = PeerTrainModule(config)
    max_tokens = min(cfg.max_tokens, get_skeleton(skeleton).max_frames // vq.config.frames_per_token)
    data = MixedTokenData(sources, cache, opts.batch_size, pad_id=cfg.pad_id, max_tokens=max_tokens, seed=opts.seed,
                          augment=opts.token_aug)
    val_batches = data.validation_batches(opts.batch_size, opts.val_items) if opts.val_items else []
    loop = LoopConfig(total_steps=opts.steps, lr=opts.lr, betas=(0.9, 0.99), weight_decay=opts.weight_decay,
                      schedule="step", warmup_steps=opts.warmup, milestones=tuple(opts.milestones), gamma=opts.gamma,
                      grad_clip=opts.grad_clip, ema_decay=opts.ema_decay, log_every=opts.log_every,
                      val_every=opts.val_every if val_batches else 0, ckpt_every=opts.ckpt_every, seed=opts.seed,
                      progress=progress, batch_size=opts.batch_size, **loop_options(opts))
    return PeerTrainer(opts, module, data, sources, text, encoder, vq, loop, info, val_batches)


def train_peer(opts: PeerTrainOptions, out: str | Path, *, resume: bool = False, resume_intact: bool = False,
               stop_after: int | None = None, allow_changes: bool = False, device: str | None = None,
               progress: bool = True) -> FitResult:
    """Train; when all steps are done the main process writes the pipeline (EMA weights when on)."""
    out = Path(out)
    with ddp.session(device) as info:
        trainer = prepare(opts, out, info, progress=progress)
        result = trainer.fit(out, resume=resume, stop_after=stop_after, resume_intact=resume_intact,
                             allow_changes=allow_changes)
        if not info.is_main:
            return result
        summary = ", ".join(f"{k} {v:.4g}" for k, v in sorted(result.metrics.items()))
        if result.interrupted or result.step < trainer.loop.total_steps:
            print(f"train-peer: stopped at step {result.step}/{trainer.loop.total_steps}; continue with --resume "
                  f"({summary})")
            return result
        weights = None
        last = result.checkpoint or ckpt.latest_checkpoint(out / "checkpoints")
        if trainer.loop.ema_decay > 0 and last is not None:
            _, tensors, _ = ckpt.read_checkpoint(last)
            weights = {k[len("ema/"):]: v for k, v in tensors.items() if k.startswith("ema/")}
        target = Path(opts.pipeline_out) if opts.pipeline_out else out / "pipeline"
        trainer.pipeline(weights).save_pretrained(target)
        print(f"train-peer: {result.step} steps of the {opts.kind} peer done; pipeline in {target} ({summary})")
        return result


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
    p.add_argument("--val-items", type=int, default=d.val_items, help="val items per validation (in order)")
    p.add_argument("--ckpt-every", type=int, default=d.ckpt_every)
    p.add_argument("--log-every", type=int, default=d.log_every)
    p.add_argument("--text-batch", type=int, default=d.text_batch, help="captions per backbone batch when caching")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--resume-intact", action="store_true",
                   help="resume; when the latest checkpoint is corrupt, from the newest intact one")
    p.add_argument("--stop-after", type=int, default=None, help="checkpoint and stop at this step (sessions)")
    p.add_argument("--device", default=None, help="cpu, cuda (default: cuda:LOCAL_RANK if available)")
    p.add_argument("--no-progress", action="store_true")
    add_loop_arguments(p)


def run(args: argparse.Namespace) -> int:
    opts = PeerTrainOptions.from_args(args)  # checks the numbers before anything loads
    for spec in opts.sources:
        parse_source(spec)
    result = train_peer(opts, args.out, resume=args.resume or args.resume_intact, resume_intact=args.resume_intact,
                        stop_after=args.stop_after, allow_changes=args.allow_changes, device=args.device,
                        progress=not args.no_progress)
    if not result.is_main:
        return 0
    return 130 if result.interrupted else 0


__all__ = ["PeerTrainConfig", "PeerTrainModule", "PeerTrainOptions", "PeerTrainer", "add_arguments", "peer_config",
           "prepare", "run", "train_peer"]
