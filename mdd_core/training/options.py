"""Command-line options of the shared loop that every trainer offers the same way (GPU speed, resume).

Each trainer has one options dataclass (what its command's flags decide) with a ``from_args``
classmethod, the one place an ``argparse.Namespace`` turns into options; Python callers build the
dataclass directly. The flags here, :func:`add_loop_arguments`, are the same in every command.
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any, TypeVar

from mdd_core.training.loop import PRECISIONS

O = TypeVar("O")
LOOP_FIELDS = ("precision", "tf32", "compile", "workers")  # may be missing from a Namespace: their defaults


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


def options_from_args(cls: type[O], args: argparse.Namespace, *, no_flag: tuple[str, ...] = (), **given: Any) -> O:
    """The options dataclass ``cls`` of parsed flags: each field from ``given`` or else from the argument
    of the same name (lists as tuples). A field with neither is an error, but for :data:`LOOP_FIELDS`
    and those named in ``no_flag`` (they keep their defaults), so a renamed flag cannot silently leave
    an option at its default."""
    values = vars(args)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in given:
            kwargs[f.name] = given[f.name]
        elif f.name in values:
            value = values[f.name]
            kwargs[f.name] = tuple(value) if isinstance(value, list) else value
        elif f.name not in LOOP_FIELDS and f.name not in no_flag:
            raise TypeError(f"{cls.__name__}.{f.name}: no such argument among the parsed flags")
    return cls(**kwargs)


def loop_options(opts: Any) -> dict[str, Any]:
    """The :class:`LoopConfig` fields of :func:`add_loop_arguments` (but ``--allow-changes``, a resume
    control) from a trainer's options dataclass, or a Namespace, with ``precision``, ``tf32``,
    ``compile`` and ``workers`` (defaults for those it lacks)."""
    return {"precision": getattr(opts, "precision", "fp32"), "tf32": getattr(opts, "tf32", False),
            "compile": getattr(opts, "compile", False), "num_workers": getattr(opts, "workers", 0)}
