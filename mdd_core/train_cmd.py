"""``mdd train``: train the HSA head and the denoiser on token caches (SPEC §10, R§4.4-§4.6, R§5).

One source::

    mdd train --vq runs/vq/model --source data=datasets/cmu,tokens=runs/cmu_tokens --out runs/mdd

Several, each with a mixing weight and its own caption-drop probability (default from the dataset's
``caption_kind``: 0.05 curated, 0.95 automatic)::

    mdd train --vq VQ --source data=CMU,tokens=CMU_TOK,weight=3 --source data=WMC,tokens=WMC_TOK,weight=1 --out RUN

Under ``torchrun`` the same command runs DDP (``--batch-size`` is the global batch). The shared loop
(``training/loop.py``) does AdamW (betas (0.9, 0.96), weight decay 4.5e-2 as the authors), linear
warm-up then step decay, gradient clipping at 0.5 on every step, optional EMA weights (used for the
pipeline when on), checkpoints and exact resume. The importance-sampling statistics of the timesteps are
buffers of the trained module, so checkpoints carry them; under DDP every rank adds every rank's L_t
to them, so they stay identical. Departure: the authors decay the lr on a loss plateau (x0.5 after
25,000 flat steps, R§5); the shared loop's schedules are pure functions of the step, so this uses
milestones instead (none by default: constant after warm-up, what a plateau schedule does on a
short run).

The parts, one job each, in ``mdd_core/diffusion/``: ``train_options.py`` (the options and flags),
``train_module.py`` (what is trained), ``train_data.py`` (sources, text cache), ``train_steps.py``
(the loss of a batch, validation), ``importance.py`` (the timestep statistics). This module puts
them together and writes the pipeline.

The frozen text backbone runs once per distinct caption (``OUT/text_cache.safetensors``); the run
ends by writing a pipeline folder (``OUT/pipeline`` or ``--pipeline-out``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
from pathlib import Path
from typing import Any

import torch
from torch import nn

from mdd_core.diffusion.data import MixedTokenData, Source, TokenBatch, training_data_record
from mdd_core.diffusion.denoiser import Denoiser
from mdd_core.diffusion.schedule import MaskReplaceSchedule
from mdd_core.diffusion.train_data import TEXT_CACHE_NAME, text_cache, token_sources
from mdd_core.diffusion.train_module import (
    MDDTrainConfig,
    MDDTrainModule,
    denoiser_config,
    schedule_config,
    text_config,
)
from mdd_core.diffusion.train_options import MDDTrainOptions, add_arguments
from mdd_core.diffusion.train_steps import NUM_BUCKETS, batch_loss, validation_metrics
from mdd_core.pipeline import MDDPipeline
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSAConfig, HSATextEncoder
from mdd_core.training import checkpoint as ckpt
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import loop_options
from mdd_core.vq.model import VQVAE

# Where callers and tests have always imported them from.
__all__ = ["MDDTrainConfig", "MDDTrainModule", "MDDTrainOptions", "NUM_BUCKETS", "TEXT_CACHE_NAME", "Trainer",
           "add_arguments", "prepare", "run", "train_mdd"]


@dataclasses.dataclass
class Trainer:
    """Everything ``fit`` needs, built from the options by :func:`prepare` (tests drive it directly)."""

    module: MDDTrainModule
    schedule: MaskReplaceSchedule
    data: MixedTokenData
    sources: list[Source]
    text_config: HSAConfig
    encoder: HSATextEncoder | None  # loaded when needed: building the text cache, writing the pipeline
    vq: VQVAE
    loop: LoopConfig
    info: ddp.DistInfo
    val_batches: list[TokenBatch]
    seed: int

    def get_batch(self, step: int) -> TokenBatch:
        return self.data.batch(step, self.info.rank, self.info.world_size)  # on CPU: the loop moves it

    def loss_fn(self, model: nn.Module, batch: TokenBatch) -> tuple[torch.Tensor, dict[str, Any]]:
        return batch_loss(model, self.module, self.schedule, batch, self.info)

    def validate(self, model: nn.Module, step: int = 0) -> dict[str, float]:
        return validation_metrics(model, self.schedule, self.val_batches, self.info.device, self.seed)

    def fit(self, out: Path, *, resume: bool = False, stop_after: int | None = None,
            resume_intact: bool = False, allow_changes: bool = False) -> FitResult:
        return fit(self.module, self.loss_fn, self.get_batch, self.loop, out, info=self.info,
                   validate=self.validate if self.val_batches else None, resume=resume, stop_after=stop_after,
                   resume_intact=resume_intact, allow_changes=allow_changes)

    def pipeline(self, weights: dict[str, torch.Tensor] | None = None) -> MDDPipeline:
        """The pipeline of the current (or the given, e.g. EMA) weights."""
        module = self.module
        if weights is not None:
            module = copy.deepcopy(self.module)
            module.load_state_dict(weights)
        if self.encoder is None:
            self.encoder = HSATextEncoder(self.text_config)
        encoder = self.encoder
        encoder.head.load_state_dict(module.head.state_dict())
        denoiser = Denoiser(module.denoiser.config)
        denoiser.load_state_dict(module.denoiser.state_dict())
        first = self.sources[0].info
        return MDDPipeline(self.vq, encoder, denoiser.cpu(), MaskReplaceSchedule(self.schedule.config),
                           skeleton=first.skeleton, fps=first.fps, training_data=training_data_record(self.sources))


def prepare(opts: MDDTrainOptions, out: str | Path, info: ddp.DistInfo | None = None, *,
            encoder: HSATextEncoder | None = None, progress: bool = True) -> Trainer:
    """Load the VQ-VAE, the sources and the text encoder, cache the text (in ``out``), build the module
    and the data.

    ``encoder``: an already loaded text encoder with the requested config. Without one, the backbone is
    loaded only if the run's text cache has to be built."""
    info = info or ddp.DistInfo()
    vq = VQVAE.from_pretrained(opts.vq)
    sources, skeleton = token_sources(opts.sources, vq, opts.spans)
    if opts.batch_size % info.world_size:
        raise ValueError(f"--batch-size {opts.batch_size} does not divide among {info.world_size} processes")
    text = text_config(opts.text_config, opts.text_backbone)
    if encoder is not None and encoder.config != text:
        raise ValueError(f"the given text encoder has config {encoder.config}, the run asks for {text}")
    cache, encoder = text_cache(sources, text, out, info, encoder=encoder, text_batch=opts.text_batch)

    den = denoiser_config(opts.denoiser_config, vq.config.nb_code, text.output_dim)
    sched = schedule_config(opts.schedule_config, den)
    config = MDDTrainConfig(denoiser=den.to_dict(), text_encoder=text.to_dict(), schedule=sched.to_dict(),
                            encoder_dim=cache.encoder_dim)
    torch.manual_seed(opts.seed)  # the same initial weights for the same seed (and on every rank)
    module = MDDTrainModule(config)
    schedule = MaskReplaceSchedule(sched)
    max_tokens = min(den.max_positions, get_skeleton(skeleton).max_frames // vq.config.frames_per_token)
    data = MixedTokenData(sources, cache, opts.batch_size, pad_id=schedule.pad_id, max_tokens=max_tokens,
                          seed=opts.seed, augment=opts.token_aug)
    val_batches = data.validation_batches(opts.batch_size, opts.val_items) if opts.val_items else []
    loop = LoopConfig(total_steps=opts.steps, lr=opts.lr, betas=(0.9, 0.96), weight_decay=opts.weight_decay,
                      schedule="step", warmup_steps=opts.warmup, milestones=tuple(opts.milestones), gamma=opts.gamma,
                      grad_clip=opts.grad_clip, ema_decay=opts.ema_decay, log_every=opts.log_every,
                      val_every=opts.val_every if val_batches else 0, ckpt_every=opts.ckpt_every, seed=opts.seed,
                      progress=progress, batch_size=opts.batch_size, keep_best=opts.select, **loop_options(opts))
    return Trainer(module, schedule, data, sources, text, encoder, vq, loop, info, val_batches, opts.seed)


def run(args: argparse.Namespace) -> int:
    result = train_mdd(MDDTrainOptions.from_args(args), args.out, resume=args.resume or args.resume_intact,
                       resume_intact=args.resume_intact, stop_after=args.stop_after,
                       allow_changes=args.allow_changes, device=args.device, progress=not args.no_progress)
    if not result.is_main:
        return 0
    return 130 if result.interrupted else 0


def train_mdd(opts: MDDTrainOptions, out: str | Path, *, resume: bool = False, resume_intact: bool = False,
              stop_after: int | None = None, allow_changes: bool = False, device: str | None = None,
              progress: bool = True) -> FitResult:
    """Train (under torchrun: DDP); when all ``opts.steps`` are done, the main process writes the pipeline
    (of the EMA weights when ``opts.ema_decay`` > 0) to ``opts.pipeline_out`` or ``OUT/pipeline``."""
    with ddp.session(device) as info:
        return _train(opts, Path(out), info, resume=resume, resume_intact=resume_intact, stop_after=stop_after,
                      allow_changes=allow_changes, progress=progress)


def _train(opts: MDDTrainOptions, out: Path, info: ddp.DistInfo, *, resume: bool, resume_intact: bool,
           stop_after: int | None, allow_changes: bool, progress: bool) -> FitResult:
    trainer = prepare(opts, out, info, progress=progress)
    if info.is_main:
        for s in trainer.sources:
            print(f"train: {s.name}: {len(s.train)} train items; sub-span captions ({opts.spans} rule): "
                  f"{s.spans_kept} kept, {s.spans_dropped} dropped")
            if not s.info.commercial_use:
                print(f"train: note: dataset {s.info.name!r} ({s.info.licence}) does not allow commercial use; "
                      "the model's model_index.json records it")
    result = trainer.fit(out, resume=resume, stop_after=stop_after, resume_intact=resume_intact,
                         allow_changes=allow_changes)
    if not info.is_main:
        return result
    summary = ", ".join(f"{k} {v:.4g}" for k, v in sorted(result.metrics.items()))
    if result.interrupted or result.step < trainer.loop.total_steps:
        print(f"train: stopped at step {result.step}/{trainer.loop.total_steps}; continue with --resume ({summary})")
        return result
    last = result.checkpoint or ckpt.latest_checkpoint(out / "checkpoints")  # None: resumed a finished run
    weights, which = ckpt.final_weights(out, last, ema=trainer.loop.ema_decay > 0, select=opts.select)
    summary = f"{which}; at the end: {summary}"
    target = Path(opts.pipeline_out) if opts.pipeline_out else out / "pipeline"
    trainer.pipeline(weights).save_pretrained(target)
    print(f"train: {result.step} steps done; pipeline in {target} ({summary})")
    return result
