"""Training checkpoints: written atomically, read back strictly, never through pickle.

A model folder holds ``config.json`` and ``model.safetensors`` (``mdd_core.pretrained``). A training
checkpoint adds ``state.safetensors`` (tensors: optimiser moments, RNG states, EMA weights) and ``state.json``
(scalars: step, optimiser hyper-parameters, data position). Folders are written to a temporary
sibling and renamed into place, so a reader sees a complete folder or none (SPEC §9, §10).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from mdd_core.errors import CheckpointError
from mdd_core.io import atomic_folder, load_tensors, read_json, remove_stale_temporaries, save_tensors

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
    from mdd_core.io import atomic_write_text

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
