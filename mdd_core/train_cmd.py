"""``mdd train``: train the HSA head and the denoiser on token caches (SPEC §10, R§4.4-§4.6, R§5).

One source::

    mdd train --vq runs/vq/model --source data=datasets/cmu,tokens=runs/cmu_tokens --out runs/mdd

Several, each with a mixing weight and its own caption-drop probability (default from the dataset's
``caption_kind``: 0.05 curated, 0.95 automatic)::

    mdd train --vq VQ --source data=CMU,tokens=CMU_TOK,weight=3 --source data=WMC,tokens=WMC_TOK,weight=1 --out RUN

Under ``torchrun`` the same command runs DDP (``--batch-size`` is the global batch). The shared loop
(``training/loop.py``) does AdamW (betas (0.9, 0.96), weight decay 4.5e-2 as the authors), linear
warm-up then step decay, gradient clipping at 0.5 on every step, optional EMA weights (used for the
pipeline when on), checkpoints and exact resume. The schedule's importance-sampling statistics are
buffers of the trained module, so checkpoints carry them; under DDP every rank adds every rank's L_t
to them, so they stay identical. Departure: the authors decay the lr on a loss plateau (x0.5 after
25,000 flat steps, R§5); the shared loop's schedules are pure functions of the step, so this uses
milestones instead (none by default: constant after warm-up, what a plateau schedule does on a
short run).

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

from mdd_core.config import ConfigBase
from mdd_core.diffusion.data import (
    SPAN_RULES,
    CaptionCache,
    MixedTokenData,
    Source,
    TokenBatch,
    all_captions,
    caption_cache_key,
    load_sources,
    parse_source,
    training_data_record,
)
from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig
from mdd_core.diffusion.schedule import MaskReplaceSchedule, ScheduleConfig
from mdd_core.errors import CheckpointError
from mdd_core.pipeline import MDDPipeline
from mdd_core.skeleton import get_skeleton
from mdd_core.text.hsa import HSAConfig, HSAHead, HSATextEncoder
from mdd_core.training import checkpoint as ckpt
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import add_loop_arguments, loop_options, options_from_args
from mdd_core.vq.model import VQVAE
from mdd_core.vq.tokenize import weights_hash

TEXT_CACHE_NAME = "text_cache.safetensors"
NUM_BUCKETS = 4  # validation loss and x0 accuracy per quarter of the timesteps


@dataclasses.dataclass
class MDDTrainConfig(ConfigBase):
    """What the trained module is made of (the checkpoints' ``config.json``)."""

    denoiser: dict
    text_encoder: dict
    schedule: dict
    encoder_dim: int  # width of the backbone's hidden states


class MDDTrainModule(nn.Module):
    """HSA head + denoiser as one module (one DDP wrapper), plus the schedule's importance statistics."""

    def __init__(self, config: MDDTrainConfig) -> None:
        super().__init__()
        self.config = config
        hsa = HSAConfig.from_dict(config.text_encoder, "text_encoder config")
        den = DenoiserConfig.from_dict(config.denoiser, "denoiser config")
        self.head = HSAHead(config.encoder_dim, len(hsa.layers), hsa.output_dim)
        self.denoiser = Denoiser(den)
        self.register_buffer("lt_history", torch.zeros(den.num_timesteps, dtype=torch.float64))
        self.register_buffer("lt_count", torch.zeros(den.num_timesteps, dtype=torch.int64))

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, states: torch.Tensor, mask: torch.Tensor,
                drop: torch.Tensor) -> torch.Tensor:
        text = self.head(states, mask, drop=drop)
        return self.denoiser(x_t, t, text.states, text.mask)


# ---------------------------------------------------------------------------
# Arguments
# ---------------------------------------------------------------------------


@dataclasses.dataclass
class MDDTrainOptions(ConfigBase):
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
    ckpt_every: int = 1000
    log_every: int = 50
    text_batch: int = 64  # captions per backbone batch when caching
    seed: int = 0
    precision: str = "fp32"  # the shared loop's speed options (training/options.py)
    tf32: bool = False
    compile: bool = False
    workers: int = 0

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
    p.add_argument("--token-aug", action="store_true", help="drop one token at head or tail with prob 1/3 (DEV)")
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


def _denoiser_config(spec: str, num_codes: int, condition_dim: int) -> DenoiserConfig:
    if spec in ("default", "paper"):
        base = DenoiserConfig.default() if spec == "default" else DenoiserConfig.paper()
        # The preset gives the shape; the codes and the condition width follow the other components.
        return dataclasses.replace(base, num_codes=num_codes, condition_dim=condition_dim)
    cfg = DenoiserConfig.load(spec)
    if cfg.num_codes != num_codes or cfg.condition_dim != condition_dim:
        raise ValueError(f"--denoiser-config {spec}: num_codes {cfg.num_codes} / condition_dim {cfg.condition_dim} "
                         f"must match the VQ-VAE's {num_codes} codes and the text encoder's {condition_dim}")
    return cfg


def _text_config(spec: str, backbone: str | None) -> HSAConfig:
    if spec == "default":
        cfg = HSAConfig.default()
    elif spec == "baseline":
        cfg = HSAConfig.baseline()
    else:
        cfg = HSAConfig.load(spec)
    return cfg if backbone is None else dataclasses.replace(cfg, backbone=backbone)


# ---------------------------------------------------------------------------
# The trainer
# ---------------------------------------------------------------------------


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
        schedule, device = self.schedule, batch.tokens.device
        # The statistics live in the module's buffers (checkpointed, restored on resume); work on a CPU copy.
        schedule.lt_history = self.module.lt_history.detach().cpu().clone()
        schedule.lt_count = self.module.lt_count.detach().cpu().clone()
        x0 = batch.tokens
        t, pt = schedule.sample_timesteps(x0.shape[0], device=device)
        x_t = schedule.q_sample(x0, t)
        logits = model(x_t, t, batch.text_states, batch.text_mask, batch.drop)
        out = schedule.training_loss(schedule.predict_log_x0(logits), x0, x_t, t, pt, update_history=False)
        all_t = torch.cat(ddp.all_gather_tensor(t, self.info))
        all_lt = torch.cat(ddp.all_gather_tensor(out.lt.to(torch.float64), self.info))
        schedule.update_history(all_t.cpu(), all_lt.cpu())  # every rank's L_t, in rank order
        with torch.no_grad():
            self.module.lt_history.copy_(schedule.lt_history)
            self.module.lt_count.copy_(schedule.lt_count)
        n = out.num_valid.to(out.vb.dtype)
        return out.loss, {"loss": out.loss.detach(), "vb": out.vb.detach().sum() / n,
                          "aux": out.aux.detach().sum() / n, "caption_drop": batch.drop.float().mean()}

    @torch.no_grad()
    def validate(self, model: nn.Module, step: int = 0) -> dict[str, float]:
        """VB term L_t per token and x0 accuracy per quarter of the timesteps, on fixed val batches."""
        schedule, t_max = self.schedule, self.schedule.num_timesteps
        gen = torch.Generator().manual_seed(self.seed + 99)
        sums = torch.zeros(NUM_BUCKETS, 3, dtype=torch.float64)  # L_t sum, correct, valid tokens
        was_training = model.training
        model.eval()
        for batch in self.val_batches:
            batch = batch.to(self.info.device)
            x0, b = batch.tokens, batch.tokens.shape[0]
            valid = x0 != schedule.pad_id
            for k in range(NUM_BUCKETS):
                lo, hi = k * t_max // NUM_BUCKETS, (k + 1) * t_max // NUM_BUCKETS
                t = torch.randint(lo, hi, (b,), generator=gen).to(x0.device)
                x_t = schedule.q_sample(x0, t, generator=gen)
                log_x0 = schedule.predict_log_x0(model(x_t, t, batch.text_states, batch.text_mask, batch.drop))
                out = schedule.training_loss(log_x0, x0, x_t, t, torch.ones(b, device=x0.device),
                                             update_history=False)
                correct = (log_x0.argmax(dim=1) == x0) & valid
                sums[k] += torch.tensor([float(out.lt.sum()), float(correct.sum()), float(valid.sum())],
                                        dtype=torch.float64)
        model.train(was_training)
        metrics = {}
        for k in range(NUM_BUCKETS):
            lo, hi = k * t_max // NUM_BUCKETS, (k + 1) * t_max // NUM_BUCKETS - 1
            metrics[f"val_lt_t{lo}-{hi}"] = float(sums[k, 0] / sums[k, 2])
            metrics[f"val_acc_t{lo}-{hi}"] = float(sums[k, 1] / sums[k, 2])
        metrics["val_loss"] = float(sums[:, 0].sum() / sums[:, 2].sum())
        return metrics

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
    specs = [parse_source(s) for s in opts.sources]
    fpt = vq.config.frames_per_token
    sources = load_sources(specs, fpt, vq_config=vq.config, vq_weights_sha256=weights_hash(vq), spans=opts.spans)
    kinds = {(s.info.skeleton, float(s.info.fps)) for s in sources}
    if len(kinds) != 1:
        raise ValueError(f"--source: all datasets must share one skeleton and fps, got {sorted(kinds)}")
    skeleton, _ = kinds.pop()
    if opts.batch_size % info.world_size:
        raise ValueError(f"--batch-size {opts.batch_size} does not divide among {info.world_size} processes")

    text_config = _text_config(opts.text_config, opts.text_backbone)
    if encoder is not None and encoder.config != text_config:
        raise ValueError(f"the given text encoder has config {encoder.config}, the run asks for {text_config}")
    captions = all_captions(sources)
    key = caption_cache_key(text_config.to_dict(), captions)
    cache_path = Path(out) / TEXT_CACHE_NAME
    ddp.check_shared_folder(out, info)  # rank 0 writes the cache there: several nodes need a shared --out
    cache = CaptionCache.load(cache_path, key) if info.is_main else None
    if info.is_main and cache is None:  # the main process builds it; the others read it after the barrier
        encoder = encoder or HSATextEncoder(text_config)
        cache = CaptionCache.build(captions, encoder, opts.text_batch)
        cache.save(cache_path, key)
    ddp.barrier(info)
    if not info.is_main:
        cache = CaptionCache.load(cache_path, key)
        if cache is None:
            raise CheckpointError(f"{cache_path}: the text cache does not match this run's captions and text encoder")

    den_config = _denoiser_config(opts.denoiser_config, vq.config.nb_code, text_config.output_dim)
    sched_config = (ScheduleConfig(num_codes=den_config.num_codes, num_timesteps=den_config.num_timesteps)
                    if opts.schedule_config is None else ScheduleConfig.load(opts.schedule_config))
    if sched_config.num_codes != den_config.num_codes or sched_config.num_timesteps != den_config.num_timesteps:
        raise ValueError(f"--schedule-config {opts.schedule_config}: codes/timesteps must match the denoiser's "
                         f"{den_config.num_codes}/{den_config.num_timesteps}")
    config = MDDTrainConfig(denoiser=den_config.to_dict(), text_encoder=text_config.to_dict(),
                            schedule=sched_config.to_dict(), encoder_dim=cache.encoder_dim)
    torch.manual_seed(opts.seed)  # the same initial weights for the same seed (and on every rank)
    module = MDDTrainModule(config)
    schedule = MaskReplaceSchedule(sched_config)
    max_tokens = min(den_config.max_positions, get_skeleton(skeleton).max_frames // fpt)
    data = MixedTokenData(sources, cache, opts.batch_size, pad_id=schedule.pad_id, max_tokens=max_tokens,
                          seed=opts.seed, augment=opts.token_aug)
    val_batches = data.validation_batches(opts.batch_size, opts.val_items) if opts.val_items else []
    loop = LoopConfig(total_steps=opts.steps, lr=opts.lr, betas=(0.9, 0.96), weight_decay=opts.weight_decay,
                      schedule="step", warmup_steps=opts.warmup, milestones=tuple(opts.milestones), gamma=opts.gamma,
                      grad_clip=opts.grad_clip, ema_decay=opts.ema_decay, log_every=opts.log_every,
                      val_every=opts.val_every if val_batches else 0, ckpt_every=opts.ckpt_every, seed=opts.seed,
                      progress=progress, batch_size=opts.batch_size, **loop_options(opts))
    return Trainer(module, schedule, data, sources, text_config, encoder, vq, loop, info, val_batches, opts.seed)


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
    weights = None
    last = result.checkpoint or ckpt.latest_checkpoint(out / "checkpoints")  # None: resumed a finished run
    if trainer.loop.ema_decay > 0 and last is not None:
        _, tensors, _ = ckpt.read_checkpoint(last)
        weights = {k[len("ema/"):]: v for k, v in tensors.items() if k.startswith("ema/")}
    target = Path(opts.pipeline_out) if opts.pipeline_out else out / "pipeline"
    trainer.pipeline(weights).save_pretrained(target)
    print(f"train: {result.step} steps done; pipeline in {target} ({summary})")
    return result
