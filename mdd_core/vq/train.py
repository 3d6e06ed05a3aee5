"""``mdd train-vq``: train the motion VQ-VAE on a dataset in HumanML3D layout (R§2.4).

One process::

    mdd train-vq --data DATASET --out runs/vq --steps 20000 --batch-size 64

Several (gloo on CPU, NCCL on GPUs; ``--batch-size`` is the global batch)::

    torchrun --nproc_per_node 4 -m mdd_core train-vq --data DATASET --out runs/vq

Data as T2M-GPT: train clips of at least ``--window`` frames, one random window per clip per draw,
clips visited in shuffled epochs, z-normalised with the dataset's Mean/Std (stored in the model).
Validation reconstructs whole val clips and reports MPJPE in mm on the joints recovered from the
features. The trained model is written to ``OUT/model`` (config.json + model.safetensors).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch

from mdd_core.config import ConfigBase
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError
from mdd_core.training import ddp
from mdd_core.training.loop import FitResult, LoopConfig, fit
from mdd_core.training.options import add_loop_arguments, loop_options, options_from_args
from mdd_core.training.sampler import EpochSampler, shard
from mdd_core.vq.losses import vq_loss
from mdd_core.vq.model import VQVAE, VQVAEConfig
from mdd_core.vq.validation import validation_metrics


@dataclasses.dataclass
class VQTrainOptions(ConfigBase):
    """What ``mdd train-vq``'s flags decide about the trained VQ-VAE (the flags' defaults are these)."""

    data: str = ""  # dataset folder in HumanML3D layout
    config: str = "default"  # 'default', 'paper' or a VQVAEConfig config.json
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
    precision: str = "fp32"  # the shared loop's speed options (training/options.py)
    tf32: bool = False
    compile: bool = False
    workers: int = 0

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> VQTrainOptions:
        """The options of parsed :func:`add_arguments` flags."""
        return options_from_args(cls, args)


def add_arguments(p: argparse.ArgumentParser) -> None:
    d = VQTrainOptions()
    p.add_argument("--data", required=True, help="dataset folder in HumanML3D layout")
    p.add_argument("--out", required=True, help="run folder: checkpoints/, metrics.jsonl, model/")
    p.add_argument("--config", default=d.config, help="'default', 'paper' or a VQVAEConfig config.json")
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
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out, if any")
    p.add_argument("--resume-intact", action="store_true",
                   help="resume; when the latest checkpoint is corrupt, from the newest intact one")
    p.add_argument("--stop-after", type=int, default=None, help="checkpoint and stop at this step (sessions)")
    p.add_argument("--device", default=None, help="cpu, cuda (default: cuda:LOCAL_RANK if available)")
    p.add_argument("--no-progress", action="store_true")
    add_loop_arguments(p)


def _model_config(spec: str, input_dim: int) -> VQVAEConfig:
    if spec == "default":
        return VQVAEConfig.default(input_dim)
    if spec == "paper":
        return VQVAEConfig.paper(input_dim)
    cfg = VQVAEConfig.load(spec)
    if cfg.input_dim != input_dim:
        raise ValueError(f"--config {spec}: input_dim {cfg.input_dim} does not match the dataset's {input_dim}")
    return cfg


def _load_split(folder: HumanML3DFolder, split: str, min_frames: int) -> tuple[list[str], list[np.ndarray]]:
    ids, clips = [], []
    for clip_id in folder.ids(split):
        if folder.motion_path(clip_id).is_file():
            motion = folder.load_motion(clip_id)
            if len(motion) >= min_frames:
                ids.append(clip_id)
                clips.append(motion)
    return ids, clips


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
    _, train = _load_split(folder, "train", opts.window)
    if not train:
        raise DatasetError(f"{opts.data}: no train clip has >= {opts.window} frames")
    torch.manual_seed(opts.seed)  # the same initial weights for the same seed (and on every rank)
    model = VQVAE(_model_config(opts.config, folder.skeleton.feature_dim))
    fpt = model.config.frames_per_token
    _, val = _load_split(folder, "val", fpt) if folder.has_split("val") else ([], [])
    if opts.val_clips:
        val = val[: opts.val_clips]
    if opts.batch_size % info.world_size:
        raise ValueError(f"--batch-size {opts.batch_size} does not divide among {info.world_size} processes")
    model.set_normalization(torch.from_numpy(mean), torch.from_numpy(std))
    norm_train = [(c - mean) / std for c in train]
    sampler = EpochSampler(len(train), opts.batch_size, opts.seed)

    def get_batch(step: int) -> torch.Tensor:  # this rank's rows only, on CPU (the loop moves them)
        idx = sampler.indices(step)
        rng = sampler.rng(step)
        starts = [int(rng.integers(0, len(norm_train[i]) - opts.window + 1)) for i in idx]
        mine = shard(np.stack([idx, starts], axis=1), info.rank, info.world_size)
        return torch.from_numpy(np.stack([norm_train[i][s : s + opts.window] for i, s in mine]))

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


def _finish(result: FitResult, model: VQVAE, out: Path, config: LoopConfig, info: ddp.DistInfo) -> None:
    if not info.is_main:
        return
    summary = ", ".join(f"{k} {v:.4g}" for k, v in sorted(result.metrics.items()))
    if result.interrupted or result.step < config.total_steps:
        print(f"train-vq: stopped at step {result.step}/{config.total_steps}; continue with --resume ({summary})")
        return
    model.save_pretrained(out / "model")
    print(f"train-vq: {result.step} steps done; model in {out / 'model'} ({summary})")
