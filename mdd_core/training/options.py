"""Command-line options of the shared loop that every trainer offers the same way (GPU speed, resume).

Each trainer has one options dataclass (what its command's flags decide) with a ``from_args``
classmethod, the one place an ``argparse.Namespace`` turns into options; Python callers build the
dataclass directly. The flags here, :func:`add_loop_arguments`, are the same in every command.
"""

from __future__ import annotations

import argparse
from typing import Any

from mdd_core.training.loop import PRECISIONS


def add_loop_arguments(p: argparse.ArgumentParser) -> None:
    """``--precision --tf32 --compile --workers --allow-changes`` (see training/loop.py)."""
    g = p.add_argument_group("speed (GPUs) and resume")
    g.add_argument("--precision", choices=tuple(PRECISIONS), default="fp32",
                   help="autocast the forward: bf16 (Ampere+ GPUs, also CPU) or fp16 (with a GradScaler)")
    g.add_argument("--tf32", action="store_true", help="TF32 matmuls and convolutions (Ampere+ GPUs)")
    g.add_argument("--compile", action="store_true", help="torch.compile the training forward")
    g.add_argument("--workers", type=int, default=0,
                   help="DataLoader worker processes building batches (0 = in the training loop)")
    g.add_argument("--allow-changes", action="store_true",
                   help="with --resume: continue although the batch size, world size or schedule changed")


def loop_arguments(args: argparse.Namespace) -> dict[str, Any]:
    """The option fields of :func:`add_loop_arguments` but ``--allow-changes`` (a resume control), by
    field name: ``precision``, ``tf32``, ``compile``, ``workers`` (defaults for arguments not given)."""
    return {"precision": getattr(args, "precision", "fp32"), "tf32": getattr(args, "tf32", False),
            "compile": getattr(args, "compile", False), "workers": getattr(args, "workers", 0)}


def loop_options(opts: Any) -> dict[str, Any]:
    """The :class:`LoopConfig` fields of :func:`add_loop_arguments`, from a trainer's options dataclass
    (or a Namespace) that has ``precision``, ``tf32``, ``compile`` and ``workers`` (defaults if not)."""
    fields = loop_arguments(opts)
    fields["num_workers"] = fields.pop("workers")
    return fields
