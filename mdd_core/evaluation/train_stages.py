"""``mdd train-eval``'s two stages, each one run of the shared loop: movement pre-training, then matching."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.evaluation.data import MatchBatch, MatchingSet, WindowSet, load_windows
from mdd_core.evaluation.evaluator import MotionTextEvaluator
from mdd_core.evaluation.train_losses import MatchingModel, MovementAutoencoder, contrastive_loss, movement_loss
from mdd_core.evaluation.train_options import TrainEvalOptions
from mdd_core.evaluation.train_scores import chance_levels, matching_scores
from mdd_core.evaluation.words import WordVectorizer
from mdd_core.io import atomic_folder, atomic_write_text, read_json
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.sampler import EpochSampler

VAL_WINDOWS = 1024  # fixed validation windows of the movement stage


def _loop_config(opts: TrainEvalOptions, total: int, per_epoch: int, progress: bool, clip: float) -> LoopConfig:
    return LoopConfig(total_steps=total, lr=opts.lr, betas=(0.9, 0.999), weight_decay=0.0, schedule="constant",
                      warmup_steps=0, grad_clip=clip, log_every=min(50, per_epoch), val_every=per_epoch,
                      ckpt_every=min(per_epoch, 1000), seed=opts.seed, progress=progress)


def _steps(epochs: float, per_epoch: int) -> int:
    return max(1, math.ceil(epochs * per_epoch - 1e-9))


def train_movement(opts: TrainEvalOptions, folder: HumanML3DFolder, mean: np.ndarray, std: np.ndarray,
                   auto: MovementAutoencoder, out: Path, info: ddp.DistInfo, progress: bool,
                   resume_intact: bool = False) -> FitResult:
    """Stage 1 in ``out``: the movement autoencoder on every train window (always resumes what is there)."""
    windows = load_windows(folder, "train", mean, std, opts.window)
    if len(windows) == 0:
        raise DatasetError(f"{folder.root}: no train clip has {opts.window} frames")
    val = load_windows(folder, "val", mean, std, opts.window) if folder.has_split("val") else WindowSet([], 1)
    bs = opts.batch_size_movement
    per_epoch = max(1, len(windows) // bs)
    sampler = EpochSampler(len(windows), bs, opts.seed)
    val_idx = val.spread(VAL_WINDOWS) if len(val) else np.zeros(0, dtype=np.int64)

    def loss_fn(model: nn.Module, x: torch.Tensor):
        recon, z = model(x)
        return movement_loss(recon, x, z, opts.lambda_sparsity, opts.lambda_smooth)

    def validate(model: nn.Module, step: int) -> dict[str, float]:
        totals: dict[str, float] = {}
        for k in range(0, len(val_idx), bs):
            x = val.batch(val_idx[k : k + bs]).to(info.device)
            _, parts = loss_fn(model, x)
            for name, v in parts.items():
                totals[name] = totals.get(name, 0.0) + float(v) * len(x)
        return {f"val_{k}": v / len(val_idx) for k, v in totals.items()}

    config = _loop_config(opts, _steps(opts.epochs_movement, per_epoch), per_epoch, progress, clip=0.0)
    if not len(val_idx):
        config.val_every = 0
    return fit(auto, loss_fn, lambda step: windows.batch(sampler.indices(step)).to(info.device), config, out,
               info=info, validate=validate, resume=True, resume_intact=resume_intact)


def train_matching(opts: TrainEvalOptions, splits: dict[str, MatchingSet], words: WordVectorizer,
                   evaluator: MotionTextEvaluator, out: Path, info: ddp.DistInfo, progress: bool,
                   resume_intact: bool = False) -> dict:
    """Stage 2 in ``out``: the text and motion encoders by contrastive matching, keeping ``out/finest``; returns
    the stage's summary (or ``interrupted``)."""
    train, bs = splits["train"], opts.batch_size
    per_epoch = max(1, len(train) // bs)
    sampler = EpochSampler(len(train), bs, opts.seed)
    val_batches = splits["val"].fixed_batches(words, bs, opts.seed) if len(splits.get("val", ())) >= 2 else []
    val_shifts = np.random.default_rng([opts.seed, 3]).integers(0, len(val_batches[0]) - 1, len(val_batches)) \
        if val_batches else []
    model = MatchingModel(evaluator)
    finest = out / "finest"
    best_path = finest / "finest.json"
    # The reference keeps the lowest validation loss; on a small corpus the hinge loss can rise while
    # retrieval improves, so R-precision is offered as the criterion too (lower is better for both keys).
    def criterion(metrics: dict) -> float:
        return metrics["val_loss"] if opts.select == "val_loss" else -metrics.get("val_top3", 0.0)

    best = criterion(read_json(best_path)) if best_path.is_file() else math.inf

    def get_batch(step: int) -> tuple[MatchBatch, int]:
        rng = sampler.rng(step)
        batch = train.batch(sampler.indices(step), words, rng)
        return batch.to(info.device), int(rng.integers(0, bs - 1))

    def loss_fn(m: nn.Module, data: tuple[MatchBatch, int]):
        text_emb, motion_emb = m(data[0])
        return contrastive_loss(text_emb, motion_emb, data[1], opts.margin)

    def save_finest(step: int, metrics: dict) -> None:
        with atomic_folder(finest) as tmp:
            model.evaluator.write_pretrained(tmp)
            atomic_write_text(tmp / "finest.json", json.dumps({"step": step, "epoch": step / per_epoch,
                                                               **metrics}, indent=2) + "\n")

    def validate(m: nn.Module, step: int) -> dict[str, float]:
        nonlocal best
        totals = {"loss": 0.0, "loss_pos": 0.0, "loss_neg": 0.0}
        for batch, shift in zip(val_batches, val_shifts, strict=True):
            _, parts = loss_fn(m, (batch.to(info.device), int(shift)))
            for k in totals:
                totals[k] += float(parts[k]) / len(val_batches)
        scores = matching_scores(m.evaluator, [b.to(info.device) for b in val_batches])
        metrics = {f"val_{k}": v for k, v in totals.items()}
        metrics.update({f"val_{k}": scores[k] for k in ("top1", "top2", "top3", "mm_dist") if k in scores})
        if criterion(metrics) < best:
            best = criterion(metrics)
            save_finest(step, metrics)
        return metrics

    config = _loop_config(opts, _steps(opts.epochs_match, per_epoch), per_epoch, progress, clip=opts.grad_clip)
    if not val_batches:
        config.val_every = 0
    result = fit(model, loss_fn, get_batch, config, out, info=info, validate=validate if val_batches else None,
                 resume=True, resume_intact=resume_intact)
    if result.interrupted:  # SIGTERM/SIGINT: the loop saved a checkpoint; --resume continues
        return {"interrupted": True, "stage": "match", "step": result.step}
    if not val_batches:  # no validation split: the last weights are the result
        save_finest(result.step, {})
    chance = chance_levels(len(val_batches[0])) if val_batches else []
    return {"match_steps": config.total_steps, "steps_per_epoch": per_epoch,
            "finest": read_json(best_path), "val_chance": chance}
