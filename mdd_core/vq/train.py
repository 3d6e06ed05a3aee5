"""``mdd train-vq``: train the motion VQ-VAE on a dataset in HumanML3D layout (R§2.4).

One process::

    mdd train-vq --data DATASET --out runs/vq --steps 20000 --batch-size 64

Several (gloo on CPU, NCCL on GPUs; ``--batch-size`` is the global batch)::

    torchrun --nproc_per_node 4 -m mdd_core train-vq --data DATASET --out runs/vq

Data as T2M-GPT: train clips of at least ``--window`` frames, one random window per clip per draw,
clips visited in shuffled epochs, z-normalised with the dataset's Mean/Std (stored in the model).
Validation reconstructs whole val clips and reports MPJPE in mm on the joints recovered from the
features. The trained model is written to ``OUT/model`` (config.json + model.safetensors). The options and
flags are in ``train_options.py``, the data (clips, windows) in ``train_data.py``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import loop_options
from mdd_core.vq.losses import vq_loss
from mdd_core.vq.model import VQVAE
from mdd_core.vq.train_data import load_split, model_config, window_batches
from mdd_core.vq.train_options import VQTrainOptions, add_arguments
from mdd_core.vq.validation import validation_metrics

__all__ = ["VQTrainOptions", "add_arguments", "run", "train_vq"]  # the options live in train_options.py


def run(args: argparse.Namespace) -> int:
    result = train_vq(VQTrainOptions.from_args(args), args.out, resume=args.resume or args.resume_intact,
                      resume_intact=args.resume_intact, stop_after=args.stop_after,
                      allow_changes=getattr(args, "allow_changes", False), device=args.device,
                      progress=not args.no_progress)
    return 130 if result.interrupted and result.is_main else 0


def train_vq(opts: VQTrainOptions, out: str | Path, *, resume: bool = False, resume_intact: bool = False,
             stop_after: int | None = None, allow_changes: bool = False, device: str | None = None,
             progress: bool = True) -> FitResult:
    """Train (under torchrun: DDP); when all ``opts.steps`` are done, the main process writes ``OUT/model``."""
    with ddp.session(device) as info:
        return _train(opts, Path(out), info, resume=resume, resume_intact=resume_intact, stop_after=stop_after,
                      allow_changes=allow_changes, progress=progress)


def _train(opts: VQTrainOptions, out: Path, info: ddp.DistInfo, *, resume: bool, resume_intact: bool,
           stop_after: int | None, allow_changes: bool, progress: bool) -> FitResult:
    folder = HumanML3DFolder(opts.data)
    skeleton = folder.info.skeleton
    mean, std = folder.mean_std()
    _, train = load_split(folder, "train", opts.window)
    if not train:
        raise DatasetError(f"{opts.data}: no train clip has >= {opts.window} frames")
    torch.manual_seed(opts.seed)  # the same initial weights for the same seed (and on every rank)
    model = _initial_model(opts, folder.skeleton.feature_dim)
    fpt = model.config.frames_per_token
    _, val = load_split(folder, "val", fpt) if folder.has_split("val") else ([], [])
    if opts.val_clips:
        val = val[: opts.val_clips]
    if opts.batch_size % info.world_size:
        raise ValueError(f"--batch-size {opts.batch_size} does not divide among {info.world_size} processes")
    model.set_normalization(torch.from_numpy(mean), torch.from_numpy(std))
    get_batch = window_batches([(c - mean) / std for c in train], opts.batch_size, opts.window, opts.seed,
                               info.rank, info.world_size)

    def loss_fn(m: torch.nn.Module, x: torch.Tensor):
        x_rec, commit, perplexity = m(x)
        loss, parts = vq_loss(x_rec, x, commit, opts.commit, opts.positions_weight)
        q = model.quantizer
        parts["perplexity"] = perplexity.detach()
        parts["usage"] = (q.last_code_count > 0).float().mean()  # codes hit by this (global) batch
        parts["alive"] = (q.code_count >= 1.0).float().mean()  # codes kept by the EMA, not reset
        return loss, parts

    val_norm = [torch.from_numpy((c[: len(c) - len(c) % fpt] - mean) / std) for c in val]

    def validate(m: VQVAE, step: int) -> dict[str, float]:
        return validation_metrics(m, val_norm, skeleton, info.device)

    config = LoopConfig(
        total_steps=opts.steps,
        lr=opts.lr,
        betas=(0.9, 0.99),
        weight_decay=0.0,
        schedule="step",
        warmup_steps=opts.warmup,
        milestones=tuple(opts.milestones),
        gamma=opts.gamma,
        ema_decay=opts.ema_decay,
        log_every=opts.log_every,
        val_every=opts.val_every if val_norm else 0,
        ckpt_every=opts.ckpt_every,
        seed=opts.seed,
        progress=progress,
        batch_size=opts.batch_size,
        **loop_options(opts),
    )
    result = fit(model, loss_fn, get_batch, config, out, info=info, validate=validate, resume=resume,
                 stop_after=stop_after, resume_intact=resume_intact, allow_changes=allow_changes)
    _finish(result, model, out, config, info)
    return result


def _initial_model(opts: VQTrainOptions, feature_dim: int) -> VQVAE:
    """A fresh model of ``--config``, or the weights of ``--init`` (fine-tuning a tokenizer on a larger corpus)."""
    if not opts.init:
        return VQVAE(model_config(opts.config, feature_dim))
    model = VQVAE.from_pretrained(opts.init)  # a missing or foreign folder: a one-line CheckpointError
    if model.config.input_dim != feature_dim:
        raise DatasetError(f"--init {opts.init}: input_dim {model.config.input_dim} does not match the dataset's "
                           f"{feature_dim}")
    return model


def _finish(result: FitResult, model: VQVAE, out: Path, config: LoopConfig, info: ddp.DistInfo) -> None:
    if not info.is_main:
        return
    summary = ", ".join(f"{k} {v:.4g}" for k, v in sorted(result.metrics.items()))
    if result.interrupted or result.step < config.total_steps:
        print(f"train-vq: stopped at step {result.step}/{config.total_steps}; continue with --resume ({summary})")
        return
    model.save_pretrained(out / "model")
    print(f"train-vq: {result.step} steps done; model in {out / 'model'} ({summary})")
