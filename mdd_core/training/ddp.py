"""Distributed data parallel in a few lines (nanoGPT's shape): torchrun's env vars -> a DistInfo.

``torchrun --nproc_per_node N mdd train-vq ...`` sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and
MASTER_PORT; without them everything runs as one process. NCCL on GPUs, gloo on CPU.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import inspect
import os
import socket
from collections.abc import Iterator
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from mdd_core.errors import CheckpointError


@dataclasses.dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def setup(device: str | None = None, timeout_s: float = 1800.0) -> DistInfo:
    """Read torchrun's environment, join the process group when WORLD_SIZE > 1, pick the device.

    ``device`` None means ``cuda:LOCAL_RANK`` when CUDA is available, else CPU.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if device is None:
        dev = torch.device(f"cuda:{local_rank}") if torch.cuda.is_available() else torch.device("cpu")
    else:
        dev = torch.device(device)
        if dev.type == "cuda" and dev.index is None:
            dev = torch.device(f"cuda:{local_rank}")
    if dev.type == "cuda":
        torch.cuda.set_device(dev)
    if world > 1 and not dist.is_initialized():
        backend = "nccl" if dev.type == "cuda" else "gloo"
        dist.init_process_group(backend, rank=rank, world_size=world, timeout=datetime.timedelta(seconds=timeout_s))
    return DistInfo(rank=rank, world_size=world, local_rank=local_rank, device=dev)


def teardown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


@contextlib.contextmanager
def session(device: str | None = None, timeout_s: float = 1800.0) -> Iterator[DistInfo]:
    """:func:`setup` on entry, :func:`teardown` on the way out (errors and interrupts included)::

        with ddp.session(opts.device) as info:
            ...  # this process's rank, world size and device
    """
    info = setup(device, timeout_s)
    try:
        yield info
    finally:
        teardown()


def wrap(model: nn.Module, info: DistInfo) -> nn.Module:
    """DDP-wrap ``model`` when distributed. Buffers are not re-broadcast each step: modules that
    need identical buffers (the VQ codebook) synchronise them themselves."""
    if not info.distributed:
        return model
    ids = [info.device.index] if info.device.type == "cuda" else None
    # Buffers are synced from rank 0 at construction either way; only the per-forward sync is off.
    if "forward_sync_buffers" in inspect.signature(DistributedDataParallel.__init__).parameters:
        return DistributedDataParallel(model, device_ids=ids, forward_sync_buffers=False)
    return DistributedDataParallel(model, device_ids=ids, broadcast_buffers=False)


def unwrap(model: nn.Module) -> nn.Module:
    return model.module if isinstance(model, DistributedDataParallel) else model


def barrier(info: DistInfo) -> None:
    if info.distributed:
        dist.barrier()


def any_rank(flag: bool, info: DistInfo) -> bool:
    """True on every rank when ``flag`` is true on any rank (e.g. a stop signal seen by one)."""
    if not info.distributed:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=info.device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def all_gather_tensor(t: torch.Tensor, info: DistInfo) -> list[torch.Tensor]:
    """Every rank's copy of ``t`` (same shape and dtype on all ranks), in rank order."""
    if not info.distributed:
        return [t]
    t = t.to(info.device).contiguous()
    out = [torch.empty_like(t) for _ in range(info.world_size)]
    dist.all_gather(out, t)
    return [o.cpu() for o in out]


def check_shared_folder(folder: str | os.PathLike, info: DistInfo) -> None:
    """Fail on every rank, naming the folder and host, unless all ranks see the same ``folder``.

    Rank 0 writes checkpoints, logs and caches there and the others read them, so under torchrun on
    several nodes the folder must be on a filesystem that every node mounts at the same path.
    """
    folder = Path(folder)
    if not info.distributed:
        return
    if info.is_main:
        folder.mkdir(parents=True, exist_ok=True)
    # rank 0's random token, given to every rank (no RNG of torch, numpy or Python is touched)
    token = torch.tensor(list(os.urandom(8)), dtype=torch.uint8) if info.is_main else torch.zeros(8, dtype=torch.uint8)
    token = all_gather_tensor(token, info)[0]
    marker = folder / f".shared-check-{bytes(token.tolist()).hex()}"
    if info.is_main:
        marker.write_text(socket.gethostname(), encoding="utf-8")
    barrier(info)
    missing = not marker.is_file()
    failed = any_rank(missing, info)
    barrier(info)
    if info.is_main:
        marker.unlink(missing_ok=True)
    if failed:
        where = f"rank {info.rank} on {socket.gethostname()}"
        raise CheckpointError(
            f"{folder}: {'this' if missing else 'another'} rank ({where if missing else 'see its error'}) does "
            "not see the files rank 0 writes there; with torchrun on several nodes, --out must be a folder on a "
            "filesystem shared by all nodes, at the same path"
        )
