"""The one training loop every trainer configures (SPEC §10, STYLE §2).

A trainer supplies a model, ``loss_fn(model, batch) -> (loss, metrics)``, ``get_batch(step)``
(this rank's batch of a step: a pure function of the step, so resuming needs no iterator state)
and optionally ``validate(model, step) -> metrics``. The loop owns the rest: AdamW, the
learning-rate schedule, gradient clipping, EMA weights, progress, the metrics log, checkpoints,
exact resume, DDP and SIGTERM/SIGINT. Metrics are only logged; the loop alone decides when to save.

Per step: lr -> batch -> loss -> backward -> clip -> AdamW -> EMA -> log -> validation -> checkpoint.

For GPUs (all off by default; each is a ``LoopConfig`` field):

* ``precision`` "bf16"/"fp16": the model's forward runs under ``torch.autocast`` and its floating
  outputs come back as float32, so ``loss_fn``'s arithmetic stays float32; fp16 adds a GradScaler
  (saved in checkpoints). ``tf32``: TF32 matmuls and convolutions. ``compile``: ``torch.compile``.
* ``num_workers`` > 0: batches are made by a DataLoader's worker processes around ``get_batch``
  (which must then be pure and return CPU tensors), pinned, and copied to the device without
  blocking. ``get_batch`` may return CPU data in any case: the loop moves it to the device.
* Host syncs: nothing is read back from the device between log steps (every ``log_every``):
  non-finite losses, the metrics (averaged over ranks: one all-reduce) and, under DDP, the
  stop flag are checked there.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import random
import signal
import socket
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
from mdd_core.training.ddp import DistInfo, all_gather_tensor, any_rank, barrier, check_shared_folder, wrap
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
    keep_best: str = ""  # a validation metric (lower is better): its best weights go to out_dir/best ("" = off)
    seed: int = 0
    progress: bool = True
    batch_size: int = 0  # the global batch, for the logs and the resume check (0 = not given)
    precision: str = "fp32"  # "fp32", "bf16" (autocast) or "fp16" (autocast + GradScaler)
    tf32: bool = False  # TF32 matmuls/convolutions on Ampere+ GPUs
    compile: bool = False  # torch.compile the training forward
    compile_backend: str = "inductor"
    num_workers: int = 0  # DataLoader worker processes around get_batch (0 = in the main loop)
    prefetch: int = 4  # batches each worker keeps ready

    def __post_init__(self) -> None:
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {SCHEDULES}, got {self.schedule!r}")
        if self.total_steps < 1 or self.ckpt_every < 1 or self.log_every < 1:
            raise ValueError("total_steps, ckpt_every and log_every must be >= 1")
        if self.precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {tuple(PRECISIONS)}, got {self.precision!r}")
        if self.num_workers < 0 or self.prefetch < 1 or self.batch_size < 0:
            raise ValueError("num_workers and batch_size must be >= 0, prefetch >= 1")


PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
# What a resumed run must share with the one it continues (LoopConfig fields; world size apart): the
# batch and the learning-rate curve. --steps may grow or shrink where the curve does not depend on it
# (the "step" and "constant" schedules: a longer run continues the same curve).
RUN_DEFINING = ("batch_size", "schedule", "lr", "warmup_steps")
CURVE_DEFINING = {"step": ("milestones", "gamma"), "cosine": ("total_steps", "min_lr"), "constant": ()}


@dataclasses.dataclass
class FitResult:
    step: int  # optimiser steps done in total
    interrupted: bool  # stopped by SIGTERM/SIGINT (a checkpoint was saved)
    metrics: dict[str, float]
    checkpoint: Path | None
    rank: int = 0  # the process that returns it (0: the main one, which writes the results)

    @property
    def is_main(self) -> bool:
        return self.rank == 0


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


class _Autocast(nn.Module):
    """Runs the wrapped module's forward under autocast; floating outputs come back as float32."""

    def __init__(self, module: nn.Module, device_type: str, dtype: torch.dtype) -> None:
        super().__init__()
        self.module, self.device_type, self.dtype = module, device_type, dtype

    def forward(self, *args: Any, **kwargs: Any) -> Any:
        with torch.autocast(self.device_type, dtype=self.dtype):
            out = self.module(*args, **kwargs)
        return _map_tensors(out, lambda t: t.float() if t.is_floating_point() else t)


def _map_tensors(obj: Any, fn: Callable[[torch.Tensor], torch.Tensor]) -> Any:
    if torch.is_tensor(obj):
        return fn(obj)
    if isinstance(obj, tuple) and hasattr(obj, "_fields"):  # a namedtuple
        return type(obj)(*(_map_tensors(o, fn) for o in obj))
    if isinstance(obj, list | tuple):
        return type(obj)(_map_tensors(o, fn) for o in obj)
    if isinstance(obj, dict):
        return {k: _map_tensors(v, fn) for k, v in obj.items()}
    return obj


def _to_device(batch: Any, device: torch.device, non_blocking: bool) -> Any:
    """Tensors and objects with a ``.to(device)`` (also inside tuples, lists, dicts) onto ``device``."""
    if torch.is_tensor(batch):
        return batch.to(device, non_blocking=non_blocking)
    if isinstance(batch, tuple) and hasattr(batch, "_fields"):
        return type(batch)(*(_to_device(b, device, non_blocking) for b in batch))
    if isinstance(batch, list | tuple):
        return type(batch)(_to_device(b, device, non_blocking) for b in batch)
    if isinstance(batch, dict):
        return {k: _to_device(v, device, non_blocking) for k, v in batch.items()}
    if callable(getattr(batch, "to", None)):
        return batch.to(device)
    return batch


class _Steps(torch.utils.data.Dataset):
    def __init__(self, get_batch: Callable[[int], Any], start: int) -> None:
        self.get_batch, self.start = get_batch, start

    def __getitem__(self, i: int) -> Any:
        return self.get_batch(self.start + i)


def _batches(get_batch: Callable[[int], Any], start: int, end: int, config: LoopConfig, info: DistInfo):
    """This rank's batches of steps start..end-1, on the device (made by DataLoader workers when asked)."""
    pinned = info.device.type == "cuda"
    if config.num_workers == 0:
        for step in range(start, end):
            yield _to_device(get_batch(step), info.device, False)
        return
    steps = _Steps(get_batch, start)
    sampler = range(end - start)  # in order: the batch of a step is a function of the step
    # A private generator: the DataLoader's worker seeds must not come from (and move) the global RNG.
    gen = torch.Generator().manual_seed(config.seed)
    loader = torch.utils.data.DataLoader(
        steps, batch_size=None, sampler=sampler, num_workers=config.num_workers, pin_memory=pinned,
        prefetch_factor=config.prefetch, generator=gen, worker_init_fn=_worker_init,
    )  # fmt: skip
    for batch in loader:
        yield _to_device(batch, info.device, pinned)


def _worker_init(worker_id: int) -> None:
    torch.set_num_threads(1)  # workers build batches; the main process keeps the cores for the model


def _check_resumable(meta: dict, config: LoopConfig, info: DistInfo, folder: Path) -> None:
    old = meta.get("loop_config", {})
    new = config.to_dict()
    fields = RUN_DEFINING + CURVE_DEFINING.get(old.get("schedule", config.schedule), ())
    known = [k for k in fields if k in old and not (k == "batch_size" and old[k] == 0)]  # 0: not recorded
    changed = [f"{k} {old[k]} -> {new[k]}" for k in known if old[k] != new[k]]
    if meta.get("world_size") is not None and meta["world_size"] != info.world_size:
        changed.append(f"world size {meta['world_size']} -> {info.world_size}")
    if changed:
        raise CheckpointError(
            f"{folder}: this run was started with other settings ({'; '.join(changed)}); "
            "resume with the same ones, or allow it (--allow-changes) to continue with the new ones"
        )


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
    allow_changes: bool = False,
) -> FitResult:
    """Train ``model`` for ``config.total_steps`` optimiser steps (or until ``stop_after``).

    Checkpoints go to ``out_dir/checkpoints/step_N`` (config.json, model.safetensors, state.*), the
    log to ``out_dir/metrics.jsonl``. With ``resume`` the latest checkpoint there is loaded and the
    run continues bit for bit as if it had never stopped; with no checkpoint yet it starts fresh.
    A corrupt latest checkpoint is refused naming the newest intact one; ``resume_intact`` resumes from
    that. Without ``resume`` a folder holding checkpoints is refused; an unwritable one before step 1.
    A checkpoint of a run with another global batch, world size or schedule is refused unless
    ``allow_changes``. Under DDP ``out_dir`` must be one folder that every rank sees (on several
    nodes: a shared filesystem). ``model`` is the raw module (its ``config`` attribute, a
    ConfigBase, goes to config.json).
    """
    info = info or DistInfo()
    out_dir = Path(out_dir)
    root = out_dir / "checkpoints"
    check_shared_folder(out_dir, info)
    model.to(info.device)
    _seed_everything(config.seed, info.rank)
    # a model may ask for parameter groups whose learning rate is a multiple ("lr_scale") of the
    # schedule's, e.g. a warm-started part tuned more gently than parts trained from scratch
    groups = model.optimizer_param_groups() if hasattr(model, "optimizer_param_groups") else model.parameters()
    optimizer = torch.optim.AdamW(groups, lr=config.lr, betas=tuple(config.betas), weight_decay=config.weight_decay)
    ema = EMAWeights(model, config.ema_decay) if config.ema_decay > 0 else None
    scaler = torch.amp.GradScaler(info.device.type, enabled=config.precision == "fp16")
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
        step = _load(folder, model, optimizer, ema, scaler, config, info, allow_changes)
    log.truncate_after(step)  # a fresh start (step 0) also drops rows of a run killed before its first checkpoint
    train_model = wrap(model, info)
    if config.compile:
        train_model = torch.compile(train_model, backend=config.compile_backend)
    if PRECISIONS[config.precision] is not None:
        train_model = _Autocast(train_model, info.device.type, PRECISIONS[config.precision])
    model_config = getattr(model, "config", None)
    if not isinstance(model_config, ConfigBase):
        model_config = None  # only our own configs go to config.json
    last_saved: Path | None = None
    sizes: dict[str, int] = {"world_size": info.world_size}  # logged with every row: what the figures are of
    if config.batch_size:
        sizes.update(batch=config.batch_size, rank_batch=config.batch_size // info.world_size)
    first_bad = torch.full((), -1, dtype=torch.long, device=info.device)  # first step with a non-finite loss

    def check_finite() -> None:
        bad = int(first_bad)  # a host sync: only at log and checkpoint steps
        if bad >= 0:
            raise FloatingPointError(f"step {bad}: loss is not finite; stopping (last checkpoint kept)")

    def save(at: int) -> Path | None:
        check_finite()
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
            if scaler.is_enabled():
                meta["grad_scaler"] = scaler.state_dict()
            path = ckpt.write_checkpoint(
                root, at, model.state_dict(), model_config, tensors, meta, keep=config.keep_checkpoints
            )
        barrier(info)
        return path

    metrics: dict[str, float] = {}
    end = config.total_steps if stop_after is None else min(config.total_steps, stop_after)
    show = config.progress and info.is_main
    if show and step < end:
        print(_banner(config, info, step, end), flush=True)
    bar = tqdm(total=config.total_steps, initial=step, disable=not show, unit="step")
    interrupted = False
    t0, since = time.perf_counter(), 0
    previous_tf32 = (torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32)
    batches = _batches(get_batch, step, end, config, info)
    with _StopFlag() as flag:
        try:
            if config.tf32:
                torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = True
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
                loss, parts = loss_fn(train_model, next(batches))
                first_bad = torch.where((first_bad < 0) & ~torch.isfinite(loss.detach()), step, first_bad)
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                if config.grad_clip > 0:
                    scaler.unscale_(optimizer)
                    parts["grad_norm"] = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                scaler.step(optimizer)
                scaler.update()
                if ema is not None:
                    ema.update(model)
                step += 1
                since += 1
                bar.update(1)
                at_log = step % config.log_every == 0 or step == end
                if at_log:
                    check_finite()
                    metrics = _reduce_metrics({"loss": loss.detach(), **parts}, info)
                    elapsed = max(time.perf_counter() - t0, 1e-9)
                    rate = since / elapsed
                    t0, since = time.perf_counter(), 0
                    speed = {"steps_per_s": rate}
                    if config.batch_size:
                        speed["samples_per_s"] = rate * config.batch_size
                    log.log(step, {"lr": lr, **metrics, **speed, **sizes})
                    bar.set_postfix(loss=f"{metrics['loss']:.4f}")
                if validate is not None and config.val_every and (step % config.val_every == 0 or step == end):
                    if info.is_main:
                        val = _run_validation(model, ema, validate, step)
                        log.log(step, val)
                        metrics.update(val)
                        if config.keep_best in val:  # the validated weights: the EMA ones when on
                            ckpt.update_best(out_dir / ckpt.BEST, step, ema.state_dict() if ema else
                                             model.state_dict(), config.keep_best, val[config.keep_best])
                    barrier(info)
                # the stop flag: every step alone; under DDP agreed by all ranks (a host sync) at log steps
                if not info.distributed or at_log or step % config.ckpt_every == 0:
                    interrupted = any_rank(flag.stop, info)
                if step % config.ckpt_every == 0 or step == end or interrupted:
                    last_saved = save(step)
                if interrupted:
                    break
        finally:
            torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = previous_tf32
            batches.close()
            bar.close()
            log.close()
    return FitResult(step=step, interrupted=interrupted, metrics=metrics, checkpoint=last_saved, rank=info.rank)


def _banner(config: LoopConfig, info: DistInfo, step: int, end: int) -> str:
    batch = (f"global batch {config.batch_size} = {info.world_size} x {config.batch_size // info.world_size} "
             f"per process" if config.batch_size else f"{info.world_size} process(es)")
    extras = [config.precision] + ["tf32"] * config.tf32 + ["compiled"] * config.compile
    workers = f"{config.num_workers} loader workers" if config.num_workers else "batches in the main process"
    host = socket.gethostname() if info.distributed else ""
    where = f" on {info.device}" + (f" ({host}, rank {info.rank}, pid {os.getpid()})" if host else "")
    return f"fit: steps {step}->{end} of {config.total_steps}, {batch}{where}; {', '.join(extras)}; {workers}"


def _reduce_metrics(parts: dict[str, Any], info: DistInfo) -> dict[str, float]:
    """The metrics averaged over ranks (one all-reduce), as floats (one device-to-host copy)."""
    keys = list(parts)
    values = torch.stack([torch.as_tensor(parts[k]).detach().float().reshape(()).to(info.device) for k in keys])
    if info.distributed:
        torch.distributed.all_reduce(values)
        values = values / info.world_size
    return dict(zip(keys, values.tolist(), strict=True))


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
    scaler: torch.amp.GradScaler,
    config: LoopConfig,
    info: DistInfo,
    allow_changes: bool,
) -> int:
    model_state, tensors, meta = ckpt.read_checkpoint(folder)
    own = model.state_dict()
    if set(own) != set(model_state) or any(own[k].shape != model_state[k].shape for k in own):
        raise CheckpointError(f"{folder}: checkpoint weights do not match {type(model).__name__} (another config?)")
    if not allow_changes:
        _check_resumable(meta, config, info, folder)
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
    if scaler.is_enabled() and "grad_scaler" in meta:
        scaler.load_state_dict(meta["grad_scaler"])
    if meta.get("world_size") != info.world_size or not _restore_rng(tensors, info):
        # A different number of processes cannot continue the old random streams exactly.
        _seed_everything(config.seed + int(meta["step"]), info.rank)
    return int(meta["step"])
