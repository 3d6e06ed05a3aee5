"""Folders on disk: written atomically, read back strictly, never through pickle.

A model folder holds ``config.json`` and ``model.safetensors``. A training checkpoint adds
``state.safetensors`` (tensors: optimiser moments, RNG states, EMA weights) and ``state.json``
(scalars: step, optimiser hyper-parameters, data position). Folders are written to a temporary
sibling and renamed into place, so a reader sees a complete folder or none (SPEC §9, §10).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from mdd_core.config import read_json  # noqa: F401  (re-exported: callers import it from here)
from mdd_core.errors import CheckpointError


@contextlib.contextmanager
def atomic_folder(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary folder next to ``path``; on success it replaces ``path`` by renames.

    On an exception (or a kill) the temporary folder is removed (or left as a hidden
    ``.name.tmp-*`` sibling that :func:`remove_stale_temporaries` cleans up); ``path`` is untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    try:
        yield tmp
        umask = os.umask(0)
        os.umask(umask)
        for root, _dirs, files in os.walk(tmp):  # subfolders too (a pipeline has one per component)
            os.chmod(root, 0o777 & ~umask)  # mkdtemp/mkstemp make private 0700/0600 entries
            for name in files:  # flush file contents before the rename makes them visible
                f = Path(root) / name
                os.chmod(f, 0o666 & ~umask)
                with open(f, "rb") as fh:
                    os.fsync(fh.fileno())
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
            os.replace(path, old / path.name)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def remove_stale_temporaries(folder: str | os.PathLike) -> None:
    """Delete ``.*.tmp-*`` / ``.*.old-*`` leftovers of writes that were killed midway."""
    folder = Path(folder)
    if not folder.is_dir():
        return
    for p in folder.iterdir():
        if p.name.startswith(".") and (".tmp-" in p.name or ".old-" in p.name) and p.is_dir():
            shutil.rmtree(p, ignore_errors=True)


def save_tensors(path: str | os.PathLike, tensors: Mapping[str, torch.Tensor], metadata: dict[str, str] | None = None):
    """Save tensors to safetensors (contiguous CPU copies; shared storage is fine)."""
    save_file({k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()}, str(path), metadata=metadata)


def load_tensors(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Load a safetensors file; a missing or corrupt file is a :class:`CheckpointError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: file not found")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise CheckpointError(f"{path}: not a readable safetensors file ({exc})") from None


def load_module_state(module: torch.nn.Module, path: str | os.PathLike) -> None:
    """Load ``path`` into ``module`` strictly: missing/unexpected keys or shape mismatches are errors."""
    state = load_tensors(path)
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise CheckpointError(
            f"{path}: weights do not match {type(module).__name__} "
            f"(missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
            f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''})"
        )
    wrong = [f"{k} {tuple(state[k].shape)} != {tuple(v.shape)}" for k, v in own.items() if state[k].shape != v.shape]
    if wrong:
        raise CheckpointError(f"{path}: shape mismatch for {type(module).__name__}: {', '.join(wrong[:5])}")
    module.load_state_dict(state, strict=True)


# -- optimiser state without pickle -------------------------------------------------------------


def flatten_optimizer_state(state: dict[str, Any]) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Split ``optimizer.state_dict()`` into tensors (``state/<param>/<key>``) and a JSON-able rest."""
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, pstate in state["state"].items():
        for key, value in pstate.items():
            if torch.is_tensor(value):
                tensors[f"state/{pid}/{key}"] = value
            else:
                scalars.setdefault(str(pid), {})[key] = value
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state["param_groups"]]
    return tensors, {"param_groups": groups, "scalar_state": scalars}


def unflatten_optimizer_state(tensors: Mapping[str, torch.Tensor], rest: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten_optimizer_state` (betas and other pairs come back as tuples)."""
    state: dict[int, dict[str, Any]] = {}
    for name, value in tensors.items():
        _, pid, key = name.split("/", 2)
        state.setdefault(int(pid), {})[key] = value
    for pid, values in rest["scalar_state"].items():
        state.setdefault(int(pid), {}).update(values)
    groups = []
    for g in rest["param_groups"]:
        groups.append({k: (tuple(v) if isinstance(v, list) and k != "params" else v) for k, v in g.items()})
    return {"state": state, "param_groups": groups}


# -- training checkpoints -------------------------------------------------------------------------

STATE_FORMAT = "mdd-training-state"
STATE_VERSION = 1
LATEST = "latest"  # text file naming the newest complete checkpoint folder


def checkpoint_name(step: int) -> str:
    return f"step_{step:08d}"


def latest_checkpoint(root: str | os.PathLike) -> Path | None:
    """The folder named by ``root/latest``, or None when there is no checkpoint yet."""
    root = Path(root)
    pointer = root / LATEST
    if not pointer.is_file():
        return None
    folder = root / pointer.read_text(encoding="utf-8").strip()
    if not folder.is_dir():
        raise CheckpointError(f"{pointer}: names {folder.name}, which does not exist")
    return folder


def write_checkpoint(
    root: str | os.PathLike,
    step: int,
    model_state: Mapping[str, torch.Tensor],
    model_config: Any,
    state_tensors: Mapping[str, torch.Tensor],
    state_json: dict[str, Any],
    keep: int = 2,
) -> Path:
    """Write ``root/step_N`` atomically, then point ``root/latest`` at it, then prune old ones."""
    from mdd_core.config import atomic_write_text

    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    remove_stale_temporaries(root)
    folder = root / checkpoint_name(step)
    with atomic_folder(folder) as tmp:
        if model_config is not None:
            model_config.save(tmp / "config.json")
        save_tensors(tmp / "model.safetensors", model_state, metadata={"format": "pt"})
        save_tensors(tmp / "state.safetensors", state_tensors, metadata={"format": STATE_FORMAT})
        body = {"format": STATE_FORMAT, "version": STATE_VERSION, "step": step, **state_json}
        (tmp / "state.json").write_text(json.dumps(body, indent=1) + "\n", encoding="utf-8")
    atomic_write_text(root / LATEST, folder.name + "\n")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for old in folders[: max(len(folders) - max(keep, 1), 0)]:
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)
    return folder


def read_checkpoint(folder: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
    """(model state, state tensors, state.json) of a checkpoint folder, checked for format."""
    folder = Path(folder)
    meta = read_json(folder / "state.json")
    if meta.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{folder / 'state.json'}: not a training state (format {meta.get('format')!r})")
    if meta.get("version") != STATE_VERSION:
        raise CheckpointError(f"{folder / 'state.json'}: state version {meta.get('version')} is not supported")
    return load_tensors(folder / "model.safetensors"), load_tensors(folder / "state.safetensors"), meta
