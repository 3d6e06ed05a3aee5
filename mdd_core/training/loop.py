"""The one training loop every trainer configures (SPEC §10, STYLE §2).

A trainer supplies a model, ``loss_fn(model, batch) -> (loss, metrics)``, ``get_batch(step)``
(this rank's batch of a step: a pure function of the step, so resuming needs no iterator state)
and optionally ``validate(model, step) -> metrics``. The loop owns the rest: AdamW, the
learning-rate schedule, gradient clipping, EMA weights, progress, the metrics log, checkpoints,
exact resume, DDP and SIGTERM/SIGINT. Metrics are only logged; the loop alone decides when to save.

Per step: lr -> batch -> loss -> backward -> clip -> AdamW -> EMA -> log -> validation -> checkpoint.
"""

from __future__ import annotations

import copy
import dataclasses
import random
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from mdd_core.config import ConfigBase
from mdd_core.errors import CheckpointError
from mdd_core.training import checkpoint as ckpt
from mdd_core.training.ddp import DistInfo, all_gather_tensor, any_rank, barrier, wrap
from mdd_core.training.ema import EMAWeights
from mdd_core.training.logging import MetricsLog
from mdd_core.training.schedules import SCHEDULES, learning_rate

LossFn = Callable[[nn.Module, Any], tuple[torch.Tensor, dict[str, Any]]]
ValidateFn = Callable[[nn.Module, int], dict[str, float]]


@dataclasses.dataclass
class LoopConfig(ConfigBase):
    total_steps: int = 1000
    lr: float = 2e-4
    betas: tuple[float, float] = (0.9, 0.99)
    weight_decay: float = 0.0
    schedule: str = "step"  # "step" (T2M-GPT), "cosine" or "constant"; see schedules.py
    warmup_steps: int = 1000
    milestones: tuple[int, ...] = ()  # "step": main-phase iterations after which lr *= gamma
    gamma: float = 0.05
    min_lr: float = 0.0  # "cosine" floor
    grad_clip: float = 0.0  # max global grad norm; 0 = off (T2M-GPT's VQ does not clip)
    ema_decay: float = 0.0  # 0 = no EMA weights
    log_every: int = 50
    val_every: int = 1000  # 0 = never
    ckpt_every: int = 1000
    keep_checkpoints: int = 2
    seed: int = 0
    progress: bool = True

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.total_steps < 1 or self.ckpt_every < 1 or self.log_every < 1:
            raise ValueError("total_steps, ckpt_every and log_every must be >= 1")


@dataclasses.dataclass
class FitResult:
    step: int  # optimiser steps done in total
    interrupted: bool  # stopped by SIGTERM/SIGINT (a checkpoint was saved)
    metrics: dict[str, float]
    checkpoint: Path | None


# -- RNG states as tensors (gathered from every rank) --------------------------------------------


# The legacy global numpy RNG is saved and seeded on purpose: code the loop calls may use it.
def _rng_tensors() -> dict[str, torch.Tensor]:
    name, keys, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002
    version, internal, py_gauss = random.getstate()
    return {
        "torch": torch.get_rng_state(),
        "numpy": torch.tensor([*keys.tolist(), pos, has_gauss], dtype=torch.int64),
        "numpy_gauss": torch.tensor([gauss], dtype=torch.float64),
        "python": torch.tensor([version, *internal], dtype=torch.int64),
        "python_gauss": torch.tensor([float("nan") if py_gauss is None else py_gauss], dtype=torch.float64),
    }


def _capture_rng(info: DistInfo) -> dict[str, torch.Tensor]:
    out = {}
    local = _rng_tensors()
    if info.device.type == "cuda":
        local["cuda"] = torch.cuda.get_rng_state(info.device)
    for key, t in local.items():
        for r, g in enumerate(all_gather_tensor(t, info)):
            out[f"rng/{key}/{r}"] = g
    return out


def _restore_rng(tensors: dict[str, torch.Tensor], info: DistInfo) -> bool:
    r = info.rank
    if f"rng/torch/{r}" not in tensors:
        return False
    torch.set_rng_state(tensors[f"rng/torch/{r}"])
    np_state = tensors[f"rng/numpy/{r}"].tolist()
    gauss = float(tensors[f"rng/numpy_gauss/{r}"][0])
    keys = np.array(np_state[:624], dtype=np.uint32)
    np.random.set_state(("MT19937", keys, np_state[624], np_state[625], gauss))  # noqa: NPY002
    py = tensors[f"rng/python/{r}"].tolist()
    py_gauss = float(tensors[f"rng/python_gauss/{r}"][0])
    random.setstate((py[0], tuple(py[1:]), None if np.isnan(py_gauss) else py_gauss))
    if info.device.type == "cuda" and f"rng/cuda/{r}" in tensors:
        torch.cuda.set_rng_state(tensors[f"rng/cuda/{r}"], info.device)
    return True


# -- signals ---------------------------------------------------------------------------------------


class _StopFlag:
    """SIGTERM/SIGINT ask for a checkpoint and a clean stop; a second SIGINT interrupts at once."""

    def __init__(self) -> None:
        self.stop = False
        self._previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.stop and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.stop = True

    def __enter__(self) -> _StopFlag:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGTERM, signal.SIGINT):
                self._previous[s] = signal.signal(s, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)


# -- the loop --------------------------------------------------------------------------------------


def _seed_everything(seed: int, rank: int) -> None:
    s = seed + 1_000_003 * rank
    torch.manual_seed(s)
    np.random.seed(s % 2**32)  # noqa: NPY002
    random.seed(s)


def fit(
    model: nn.Module,
    loss_fn: LossFn,
    get_batch: Callable[[int], Any],
    config: LoopConfig,
    out_dir: str | Path,
    *,
    info: DistInfo | None = None,
    validate: ValidateFn | None = None,
    resume: bool = False,
    stop_after: int | None = None,
    resume_intact: bool = False,
) -> FitResult:
    """Train ``model`` for ``config.total_steps`` optimiser steps (or until ``stop_after``).

    Checkpoints go to ``out_dir/checkpoints/step_N`` (config.json, model.safetensors, state.*), the
    log to ``out_dir/metrics.jsonl``. With ``resume`` the latest checkpoint there is loaded and the
    run continues bit for bit as if it had never stopped; with no checkpoint yet it starts fresh.
    A corrupt latest checkpoint is refused naming the newest intact one; ``resume_intact`` resumes from
    that. Without ``resume`` a folder holding checkpoints is refused; an unwritable one before step 1.
    ``model`` is the raw module (its ``config`` attribute, a ConfigBase, goes to config.json).
    """
    info = info or DistInfo()
    out_dir = Path(out_dir)
    root = out_dir / "checkpoints"
    model.to(info.device)
    _seed_everything(config.seed, info.rank)
    # a model may ask for parameter groups whose learning rate is a multiple ("lr_scale") of the
    # schedule's, e.g. a warm-started part tuned more gently than parts trained from scratch
    groups = model.optimizer_param_groups() if hasattr(model, "optimizer_param_groups") else model.parameters()
    optimizer = torch.optim.AdamW(groups, lr=config.lr, betas=tuple(config.betas), weight_decay=config.weight_decay)
    ema = EMAWeights(model, config.ema_decay) if config.ema_decay > 0 else None
    log = MetricsLog(out_dir, enabled=info.is_main)
    step = 0
    if not resume and ckpt.has_earlier_run(root):
        raise CheckpointError(f"{root}: holds checkpoints of an earlier run; resume it or choose another folder")
    if info.is_main:  # the first save must not be where a read-only folder is found
        ckpt.check_writable(out_dir)
        ckpt.check_writable(root)
    folder = None
    if resume:
        warn = (lambda m: print(f"warning: {m}", file=sys.stderr)) if info.is_main else None
        folder = ckpt.resume_checkpoint(root, fall_back=resume_intact, quarantine=info.is_main, warn=warn)
    if folder is not None:
        step = _load(folder, model, optimizer, ema, config, info)
    log.truncate_after(step)  # a fresh start (step 0) also drops rows of a run killed before its first checkpoint
    train_model = wrap(model, info)
    model_config = getattr(model, "config", None)
    if not isinstance(model_config, ConfigBase):
        model_config = None  # only our own configs go to config.json
    last_saved: Path | None = None

    def save(at: int) -> Path | None:
        rng = _capture_rng(info)  # collective: every rank takes part
        path = None
        if info.is_main:
            tensors = {**rng}
            opt_tensors, opt_rest = ckpt.flatten_optimizer_state(optimizer.state_dict())
            tensors.update({f"optimizer/{k}": v for k, v in opt_tensors.items()})
            if ema is not None:
                tensors.update({f"ema/{k}": v for k, v in ema.state_dict().items()})
            meta = {
                "data_position": at,
                "world_size": info.world_size,
                "loop_config": config.to_dict(),
                "optimizer": opt_rest,
            }
            path = ckpt.write_checkpoint(
                root, at, model.state_dict(), model_config, tensors, meta, keep=config.keep_checkpoints
            )
        barrier(info)
        return path

    metrics: dict[str, float] = {}
    end = config.total_steps if stop_after is None else min(config.total_steps, stop_after)
    bar = tqdm(total=config.total_steps, initial=step, disable=not (config.progress and info.is_main), unit="step")
    interrupted = False
    t0 = time.perf_counter()
    with _StopFlag() as flag:
        try:
            while step < end:
                lr = learning_rate(
                    config.schedule,
                    step,
                    config.lr,
                    config.warmup_steps,
                    config.total_steps,
                    config.milestones,
                    config.gamma,
                    config.min_lr,
                )
                for group in optimizer.param_groups:
                    group["lr"] = lr * group.get("lr_scale", 1.0)
                train_model.train()
                loss, parts = loss_fn(train_model, get_batch(step))
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"step {step}: loss is {loss.item()}; stopping (last checkpoint kept)")
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.grad_clip > 0:
                    parts["grad_norm"] = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                optimizer.step()
                if ema is not None:
                    ema.update(model)
                step += 1
                bar.update(1)
                if step % config.log_every == 0 or step == end:
                    metrics = {k: float(v) for k, v in parts.items()}
                    rate = config.log_every / max(time.perf_counter() - t0, 1e-9)
                    t0 = time.perf_counter()
                    log.log(step, {"lr": lr, **metrics, "steps_per_s": rate})
                    bar.set_postfix(loss=f"{metrics.get('loss', float(loss.detach())):.4f}")
                if validate is not None and config.val_every and (step % config.val_every == 0 or step == end):
                    if info.is_main:
                        val = _run_validation(model, ema, validate, step)
                        log.log(step, val)
                        metrics.update(val)
                    barrier(info)
                interrupted = any_rank(flag.stop, info)
                if step % config.ckpt_every == 0 or step == end or interrupted:
                    last_saved = save(step)
                if interrupted:
                    break
        finally:
            bar.close()
            log.close()
    return FitResult(step=step, interrupted=interrupted, metrics=metrics, checkpoint=last_saved)


def _run_validation(model: nn.Module, ema: EMAWeights | None, validate: ValidateFn, step: int) -> dict[str, float]:
    target = model
    if ema is not None:
        target = copy.deepcopy(model)
        ema.copy_to(target)
    was_training = model.training
    target.eval()
    try:
        with torch.no_grad():
            return {k: float(v) for k, v in validate(target, step).items()}
    finally:
        model.train(was_training)


def _load(
    folder: Path,
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    ema: EMAWeights | None,
    config: LoopConfig,
    info: DistInfo,
) -> int:
    model_state, tensors, meta = ckpt.read_checkpoint(folder)
    own = model.state_dict()
    if set(own) != set(model_state) or any(own[k].shape != model_state[k].shape for k in own):
        raise CheckpointError(f"{folder}: checkpoint weights do not match {type(model).__name__} (another config?)")
    model.load_state_dict(model_state)
    opt_tensors = {k[len("optimizer/") :]: v for k, v in tensors.items() if k.startswith("optimizer/")}
    try:
        optimizer.load_state_dict(ckpt.unflatten_optimizer_state(opt_tensors, meta["optimizer"]))
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"{folder}: optimizer state does not fit this model ({exc})") from None
    if ema is not None:
        ema_state = {k[len("ema/") :]: v for k, v in tensors.items() if k.startswith("ema/")}
        if ema_state:
            ema.load_state_dict(ema_state)
        else:  # EMA switched on for a run that had none: start it from the current weights
            ema.shadow = {k: v.detach().clone() for k, v in model.state_dict().items()}
    if meta.get("world_size") != info.world_size or not _restore_rng(tensors, info):
        # A different number of processes cannot continue the old random streams exactly.
        _seed_everything(config.seed + int(meta["step"]), info.rank)
    return int(meta["step"])
