"""Can this Python run the add-on's worker? ``mdd_core`` (an installed mdd-motion or a checkout), torch, a model.

The add-on's preferences show the answer in one line under 'Worker Python'. Any interpreter with
the package installed will do (``pip install mdd-motion``), not only the project's ``.venv``. The
look costs one short subprocess and never imports torch (``find_spec`` only). No ``bpy`` here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass

__all__ = ["PythonStatus", "check_python", "cached_status"]

# Run by the interpreter under test (``python -c PROBE MODEL_DIR``), or exec'd here for Blender's own Python.
PROBE = r"""
import importlib.metadata, importlib.util, json, os, sys

def version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "?"

def probe(model_dir):
    found = {"python": sys.version.split()[0], "mdd_core": None, "torch": None, "model": model_dir, "has_model": False}
    if importlib.util.find_spec("torch") is not None:
        found["torch"] = version("torch")
    if importlib.util.find_spec("mdd_core") is not None and importlib.util.find_spec("mdd_core.pipeline") is not None:
        import mdd_core
        found["mdd_core"] = getattr(mdd_core, "__version__", "?")
        if not model_dir:
            try:
                from mdd_core.resources import DEFAULT_MODEL_DIR
                found["model"] = str(DEFAULT_MODEL_DIR)
            except ImportError:  # an mdd_core older than mdd_core.resources
                found["model"] = os.path.join(os.path.dirname(os.path.dirname(mdd_core.__file__)), "assets",
                                              "default_model")
    if found["model"]:
        found["has_model"] = os.path.isfile(os.path.join(found["model"], "model_index.json"))
    return found

if __name__ == "__main__":
    print(json.dumps(probe(sys.argv[1] if len(sys.argv) > 1 else "")))
"""


@dataclass(frozen=True)
class PythonStatus:
    ready: bool
    line: str  # what the preferences show


def _probe_here(model_dir: str) -> dict:
    scope: dict = {"__name__": "mdd_python_check"}
    exec(compile(PROBE, "python_check.PROBE", "exec"), scope)
    return scope["probe"](model_dir)


def _describe(who: str, found: dict, blender: bool = False) -> PythonStatus:
    lacks = " and ".join(name for name in ("mdd_core", "torch") if not found.get(name))
    if lacks and blender:
        return PythonStatus(False, f"{who} lacks {lacks}: set 'Worker Python' to a Python with mdd-motion "
                                       "installed")  # fmt: skip
    if lacks:
        fix = "pip install torch==2.13.0" if lacks == "torch" else "pip install mdd-motion"
        return PythonStatus(False, f"{who} lacks {lacks}: {fix} into it")
    if not found.get("has_model"):
        return PythonStatus(False, f"{who}: no model at {found.get('model')} (model_index.json missing); "
                                        "reinstall mdd-motion or set 'Model folder'")  # fmt: skip
    return PythonStatus(True, f"Ready: {who} has mdd_core {found['mdd_core']}, torch {found['torch']}, "
                                   f"model {found['model']}")  # fmt: skip


def check_python(python: str = "", model_dir: str = "", timeout: float = 60.0) -> PythonStatus:
    """One-line status of ``python`` (``""``: Blender's own) for running the worker with ``model_dir``
    (``""``: the package's default model)."""
    if not python:
        return _describe("Blender's Python", _probe_here(model_dir), blender=True)
    path = os.path.abspath(os.path.expanduser(python))
    who = f"Worker Python {path}"
    if not os.path.isfile(path):
        return PythonStatus(False, f"{who}: no such file")
    try:
        done = subprocess.run([path, "-c", PROBE, model_dir], capture_output=True, text=True, timeout=timeout,
                              stdin=subprocess.DEVNULL)
    except (OSError, subprocess.TimeoutExpired) as err:
        return PythonStatus(False, f"{who}: cannot run it ({err})")
    try:
        found = json.loads(done.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        return PythonStatus(False, f"{who}: not a working Python ({last})")
    if found["python"].split(".")[:2] != ["3", "11"]:
        return PythonStatus(False, f"{who} is Python {found['python']}; mdd-motion needs 3.11")
    return _describe(who, found)


_CACHE: dict[tuple[str, str], tuple[float, PythonStatus]] = {}
CACHE_SECONDS = 15.0  # the preferences redraw often; a pip install shows up within this


def cached_status(python: str = "", model_dir: str = "") -> PythonStatus:
    """``check_python``, remembered for ``CACHE_SECONDS`` per (python, model folder)."""
    key = (python, model_dir)
    now = time.monotonic()
    if key not in _CACHE or now - _CACHE[key][0] > CACHE_SECONDS:
        _CACHE[key] = (now, check_python(python, model_dir))
    return _CACHE[key][1]


if __name__ == "__main__":  # python -m blender_addon.python_check [PYTHON [MODEL_DIR]]
    status = check_python(*sys.argv[1:3])
    print(status.line)
    sys.exit(0 if status.ready else 1)
