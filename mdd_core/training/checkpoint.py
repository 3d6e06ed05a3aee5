"""Training checkpoints: written atomically, read back strictly, never through pickle.

A model folder holds ``config.json`` and ``model.safetensors`` (``mdd_core.pretrained``). A training
checkpoint adds ``state.safetensors`` (tensors: optimiser moments, RNG states, EMA weights),
``state.json`` (scalars: step, optimiser hyper-parameters, data position) and ``checksums.json`` (the
SHA-256 of every other file, checked before a resume). Folders are written to a temporary sibling and
renamed into place, so a reader sees a complete folder or none (SPEC §9, §10).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

from mdd_core.errors import CheckpointError
from mdd_core.io import (  # read_json is re-exported: callers import it from here
    atomic_folder,
    atomic_write_text,
    load_tensors,
    read_json,
    remove_stale_temporaries,
    save_tensors,
)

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
STATE_VERSION = 2  # 2: checksums.json (version 1 checkpoints have none and are read unchecked)
LATEST = "latest"  # text file naming the newest complete checkpoint folder
CHECKSUMS = "checksums.json"
CHECKSUMS_FORMAT = "mdd-checksums"
_STEP_FOLDER = re.compile(r"step_(\d{8,})")


def checkpoint_name(step: int) -> str:
    return f"step_{step:08d}"


def checkpoint_folders(root: str | os.PathLike) -> list[Path]:
    """The ``step_N`` folders under ``root``, oldest first (leftovers and renamed folders excluded)."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [p for p in root.iterdir() if _STEP_FOLDER.fullmatch(p.name) and p.is_dir()]
    return sorted(found, key=lambda p: int(p.name[len("step_"):]))


def has_earlier_run(root: str | os.PathLike) -> bool:
    """True when ``root`` holds a ``latest`` pointer or any step folder."""
    return (Path(root) / LATEST).is_file() or bool(checkpoint_folders(root))


def latest_checkpoint(root: str | os.PathLike) -> Path | None:
    """The folder named by ``root/latest``; without a usable pointer the newest step folder
    (a pointer lost or naming a removed folder is recovered); None when there is no checkpoint."""
    root = Path(root)
    pointer = root / LATEST
    folders = checkpoint_folders(root)
    if pointer.is_file():
        name = pointer.read_text(encoding="utf-8", errors="replace").strip()
        folder = root / name
        if _STEP_FOLDER.fullmatch(name) and folder.is_dir():
            return folder
        if not folders:
            raise CheckpointError(f"{pointer}: names {name[:80]!r}, which does not exist")
    return folders[-1] if folders else None


def file_sha256(path: str | os.PathLike) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_checksums(folder: str | os.PathLike) -> None:
    """``folder/checksums.json``: the SHA-256 of every file below ``folder`` (relative paths)."""
    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.name != CHECKSUMS)
    body = {"format": CHECKSUMS_FORMAT, "files": {p.relative_to(folder).as_posix(): file_sha256(p) for p in files}}
    (folder / CHECKSUMS).write_text(json.dumps(body, indent=1) + "\n", encoding="utf-8")


def verify_checksums(folder: str | os.PathLike) -> None:
    """Check every file listed in ``folder/checksums.json``; a missing, changed or extra file is a
    :class:`CheckpointError` naming it."""
    folder = Path(folder)
    manifest = read_json(folder / CHECKSUMS)
    files = manifest.get("files")
    if manifest.get("format") != CHECKSUMS_FORMAT or not isinstance(files, dict):
        raise CheckpointError(f"{folder / CHECKSUMS}: not a checksum list")
    for name, expected in files.items():
        path = folder / name
        if not isinstance(name, str) or ".." in Path(name).parts or Path(name).is_absolute():
            raise CheckpointError(f"{folder / CHECKSUMS}: bad file name {name!r}")
        if not path.is_file():
            raise CheckpointError(f"{path}: missing (listed in {CHECKSUMS})")
        if file_sha256(path) != expected:
            raise CheckpointError(f"{path}: checksum mismatch (the file is corrupt)")
    extra = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*")
                   if p.is_file() and p.name != CHECKSUMS and p.relative_to(folder).as_posix() not in files)
    if extra:
        raise CheckpointError(f"{folder / extra[0]}: not listed in {CHECKSUMS}")


def check_writable(folder: str | os.PathLike) -> None:
    """Create ``folder`` if needed and prove a file can be written there (before any work is done)."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CheckpointError(f"{folder}: not writable ({exc.strerror or exc})") from None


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
        write_checksums(tmp)
    atomic_write_text(root / LATEST, folder.name + "\n")
    folders = checkpoint_folders(root)
    for old in folders[: max(len(folders) - max(keep, 1), 0)]:
        if old != folder:
            shutil.rmtree(old, ignore_errors=True)
    return folder


BEST = "best"  # beside checkpoints/: the weights of the best validation so far (LoopConfig.keep_best)


def update_best(folder: str | os.PathLike, step: int, weights: Mapping[str, torch.Tensor], metric: str,
                value: float) -> bool:
    """Write ``weights`` to ``folder`` (model.safetensors + best.json) when ``value`` of ``metric`` is below the
    stored one, or the stored one is of this step or later (a resumed run validating the same step again).
    An output of the run for choosing a checkpoint by validation, not training state."""
    folder = Path(folder)
    info_path = folder / "best.json"
    if info_path.is_file():
        old = read_json(info_path)
        if old.get("metric") == metric and value >= old["value"] and step > old["step"]:
            return False
    with atomic_folder(folder) as tmp:
        save_tensors(tmp / "model.safetensors", dict(weights), metadata={"format": "pt"})
        body = {"metric": metric, "value": float(value), "step": int(step)}
        (tmp / "best.json").write_text(json.dumps(body, indent=1) + "\n", encoding="utf-8")
    return True


def read_best(folder: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """(weights, best.json) of a folder written by :func:`update_best`; CheckpointError when there is none."""
    folder = Path(folder)
    if not (folder / "best.json").is_file():
        raise CheckpointError(f"{folder}: no best weights (the run validated no step with that metric)")
    return load_tensors(folder / "model.safetensors"), read_json(folder / "best.json")


def final_weights(out: str | os.PathLike, last: Path | None, *, ema: bool, select: str = ""
                  ) -> tuple[dict[str, torch.Tensor] | None, str]:
    """The weights a finished run ships, and a note saying which: the best validated ones (``select``, from
    ``OUT/best``), else the EMA weights of the last checkpoint (``ema``), else None (the model as it ends)."""
    if select:
        weights, best = read_best(Path(out) / BEST)
        return weights, f"chosen: step {best['step']} ({best['metric']} {best['value']:.4g})"
    if ema and last is not None:
        _, tensors, _ = read_checkpoint(last)
        return {k[len("ema/"):]: v for k, v in tensors.items() if k.startswith("ema/")}, "EMA weights"
    return None, "last step"


def check_checkpoint(folder: str | os.PathLike) -> dict:
    """state.json of a checkpoint folder after checking its format and every file's checksum."""
    folder = Path(folder)
    meta = read_json(folder / "state.json")
    if meta.get("format") != STATE_FORMAT:
        raise CheckpointError(f"{folder / 'state.json'}: not a training state (format {meta.get('format')!r})")
    if meta.get("version") not in (1, STATE_VERSION):
        raise CheckpointError(f"{folder / 'state.json'}: state version {meta.get('version')} is not supported")
    if meta["version"] >= 2:
        verify_checksums(folder)
    return meta


def read_checkpoint(folder: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor], dict]:
    """(model state, state tensors, state.json) of a checkpoint folder, checked for format and checksums."""
    folder = Path(folder)
    meta = check_checkpoint(folder)
    return load_tensors(folder / "model.safetensors"), load_tensors(folder / "state.safetensors"), meta


def resume_checkpoint(root: str | os.PathLike, *, fall_back: bool = False, quarantine: bool = True,
                      warn: Callable[[str], Any] | None = None) -> Path | None:
    """The checkpoint to resume from: the latest, checked. When it is corrupt, the newest intact
    other one is named in the error, or with ``fall_back`` returned; with ``quarantine`` (the main
    process) the corrupt folders are then renamed ``step_N.corrupt`` and ``latest`` points at the intact
    one, so nothing resumes from them later. ``warn`` gets a one-line notice."""
    root = Path(root)
    newest = latest_checkpoint(root)
    if newest is None:
        return None
    try:
        check_checkpoint(newest)
        return newest
    except CheckpointError as exc:
        problem = str(exc)
    bad = [newest]
    for folder in reversed([p for p in checkpoint_folders(root) if p != newest]):  # complete, as all step folders
        try:
            check_checkpoint(folder)
        except CheckpointError:
            bad.append(folder)
            continue
        if not fall_back:
            raise CheckpointError(f"{problem}; {folder.name} is intact: resume from it with --resume-intact "
                                  f"(the steps after it are trained again)")
        for corrupt in bad if quarantine else ():
            target, n = corrupt.with_name(corrupt.name + ".corrupt"), 1
            while target.exists():
                target, n = corrupt.with_name(f"{corrupt.name}.corrupt{n}"), n + 1
            os.replace(corrupt, target)
        if quarantine:
            atomic_write_text(root / LATEST, folder.name + "\n")
        if warn is not None:
            warn(f"resuming from {folder} ({', '.join(p.name for p in bad)} corrupt, kept as *.corrupt)")
        return folder
    raise CheckpointError(f"{problem}; no earlier intact checkpoint in {root}")
