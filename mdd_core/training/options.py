"""Command-line options of the shared loop that every trainer offers the same way (GPU speed, resume).

Each trainer has one options dataclass (what its command's flags decide) with a ``from_args``
classmethod, the one place an ``argparse.Namespace`` turns into options; Python callers build the
dataclass directly. The flags here, :func:`add_loop_arguments`, are the same in every command.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any, TypeVar

from mdd_core.training.loop import PRECISIONS

O = TypeVar("O")


@dataclasses.dataclass(kw_only=True)
class LoopOptions:
    """The shared loop's speed options, a base of every trainer's options that offers
    :func:`add_loop_arguments` (keyword-only, so the trainer's own fields keep their order)."""

    precision: str = "fp32"  # autocast of the forward: fp32, bf16 or fp16 (training/loop.py)
    tf32: bool = False
    compile: bool = False
    workers: int = 0  # DataLoader worker processes (0 = batches built in the loop)


LOOP_FIELDS = tuple(f.name for f in dataclasses.fields(LoopOptions))  # may be missing from a Namespace


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """``--resume --resume-intact --stop-after --device --no-progress``: how a trainer's run is driven."""
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out, if any")
    p.add_argument("--resume-intact", action="store_true",
                   help="resume; when the latest checkpoint is corrupt, from the newest intact one")
    p.add_argument("--stop-after", type=int, default=None, help="checkpoint and stop at this step (sessions)")
    p.add_argument("--device", default=None, help="cpu, cuda (default: cuda:LOCAL_RANK if available)")
    p.add_argument("--no-progress", action="store_true")


def add_loop_arguments(p: argparse.ArgumentParser) -> None:
    """``--precision --tf32 --compile --workers --allow-changes`` (see training/loop.py)."""
    d = LoopOptions()
    g = p.add_argument_group("speed (GPUs) and resume")
    g.add_argument("--precision", choices=tuple(PRECISIONS), default=d.precision,
                   help="autocast the forward: bf16 (Ampere+ GPUs, also CPU) or fp16 (with a GradScaler)")
    g.add_argument("--tf32", action="store_true", help="TF32 matmuls and convolutions (Ampere+ GPUs)")
    g.add_argument("--compile", action="store_true", help="torch.compile the training forward")
    g.add_argument("--workers", type=int, default=d.workers,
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
    d = LoopOptions()
    return {"precision": getattr(opts, "precision", d.precision), "tf32": getattr(opts, "tf32", d.tf32),
            "compile": getattr(opts, "compile", d.compile), "num_workers": getattr(opts, "workers", d.workers)}


def check_run_folder(opts: Any, out: Path, resume: bool, *, may_change: tuple[str, ...], command: str) -> None:
    """Write ``OUT/options.json`` (``opts`` a ConfigBase dataclass). A resume must match the saved options but
    for the fields in ``may_change``; a fresh run needs an empty or new folder; ``command`` names the run kind."""
    saved = out / "options.json"
    if resume and saved.is_file():
        old, new = type(opts).load(saved).to_dict(), opts.to_dict()
        changed = sorted(k for k in new if k not in may_change and old.get(k) != new[k])
        if changed:
            free = " and ".join("--" + k.replace("_", "-") for k in may_change)
            raise ValueError(f"--resume: {out} was trained with other options ({', '.join(changed)}); "
                             f"only {free} may change")
    elif out.exists() and any(out.iterdir()):
        hint = f"it is not a {command} run" if resume else "pass --resume to continue that run"
        raise ValueError(f"--out {out}: not empty; {hint}, or choose another folder")
    out.mkdir(parents=True, exist_ok=True)
    opts.save(saved)
