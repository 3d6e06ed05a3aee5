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
The options and flags are in ``train_options.py``; this module builds the run and writes the pipeline.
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
from mdd_core.diffusion.data import MixedTokenData, Source, TokenBatch, parse_source, training_data_record
from mdd_core.diffusion.denoiser import DenoiserConfig
from mdd_core.diffusion.train_data import text_cache, token_sources
from mdd_core.diffusion.train_module import text_config
from mdd_core.peers.ar import ARConfig
from mdd_core.peers.masked import MaskedConfig
from mdd_core.peers.pipeline import PEER_CLASSES, PeerPipeline
from mdd_core.peers.train_options import PeerTrainOptions, add_arguments
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSAConfig, HSAHead, HSATextEncoder
from mdd_core.training import checkpoint as ckpt
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import loop_options
from mdd_core.vq.model import VQVAE

CONFIG_CLASSES: dict[str, type] = {"ar": ARConfig, "masked": MaskedConfig}
MASKED_CAPTION_DROP = 0.1  # MoMask's condition drop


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
        d = DenoiserConfig.default()  # the same CPU cost per step as MDD's default denoiser
        return cls(num_codes=num_codes, condition_dim=condition_dim, num_layers=d.num_layers, width=d.width,
                   num_heads=d.num_heads, mlp_ratio=d.mlp_ratio, max_positions=d.max_positions)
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
                      progress=progress, batch_size=opts.batch_size, keep_best=opts.select, **loop_options(opts))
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
        last = result.checkpoint or ckpt.latest_checkpoint(out / "checkpoints")
        weights, which = ckpt.final_weights(out, last, ema=trainer.loop.ema_decay > 0, select=opts.select)
        summary = f"{which}; at the end: {summary}"
        target = Path(opts.pipeline_out) if opts.pipeline_out else out / "pipeline"
        trainer.pipeline(weights).save_pretrained(target)
        print(f"train-peer: {result.step} steps of the {opts.kind} peer done; pipeline in {target} ({summary})")
        return result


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
