"""From a prompt to keyed samples in the scene, given a generation function.

The model side is plugged in as ``generate_fn(prompt, length, samples, scale, steps,
seed, callback) -> joints (S, T, 22, 3)`` (metres, Y up, 20 fps), the argument names of
``MDDPipeline.__call__`` (STYLE §1). ``find_generate_fn`` resolves it (SPEC §13): the
pipeline in this process when ``torch`` and ``mdd_core`` import here (the project's venv
with the ``bpy`` module), else a worker process run by the Python set in the add-on's
preferences. ``start_job`` starts the same worker request without waiting, for the modal
operator: inside Blender's UI generation always runs in a worker, so the UI never blocks.
``generate_into_scene`` does everything after that and undoes its own changes if any step fails.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from . import posemath as pm
from .keying import KeyedMotion, key_motion
from .rig import build_rig
from .worker_client import GenerationCancelled, GenerationJob, shared_worker

__all__ = ["GenerateRequest", "ModelUnavailableError", "GenerationCancelled", "find_generate_fn", "start_job",
           "resolve_worker_python", "in_process_available", "device_name", "generate_into_scene",
           "GenerateFn"]  # fmt: skip

GenerateFn = Callable[..., np.ndarray]
DEVICES = {"CPU": "cpu", "GPU": "cuda", "cpu": "cpu", "cuda": "cuda"}  # preferences' (and torch's) names


class ModelUnavailableError(RuntimeError):
    """No text-to-motion model can be run from here."""


@dataclass(frozen=True)
class GenerateRequest:
    prompt: str
    length: int  # frames at 20 fps, 40..196, a multiple of 4
    samples: int = 1
    scale: float | None = 4.0  # None: the model's default
    steps: int | None = 100  # None: the model's default
    seed: int = 0
    in_place: bool = False

    def check(self) -> None:
        if not self.prompt.strip():
            raise ValueError("prompt: must not be empty")
        if not (40 <= self.length <= 196 and self.length % 4 == 0):
            raise ValueError(f"length: {self.length} frames; expected 40..196 and a multiple of 4")
        if self.samples < 1:
            raise ValueError(f"samples: {self.samples}; expected at least 1")
        if self.steps is not None and not 1 <= self.steps <= 100:
            raise ValueError(f"steps: {self.steps}; expected 1..100")
        if self.scale is not None and self.scale < 0:
            raise ValueError(f"scale: {self.scale}; expected >= 0")


def device_name(device: str) -> str:
    """The preferences' device (CPU, GPU; or cpu, cuda) as a torch device name."""
    try:
        return DEVICES[device]
    except KeyError:
        raise ValueError(f"device {device!r}: expected CPU or GPU (cpu or cuda)") from None


def _package_parent(name: str) -> str | None:
    """The folder holding package ``name`` as this Python would import it, without importing it."""
    try:
        spec = importlib.util.find_spec(name)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return str(Path(next(iter(spec.submodule_search_locations))).parent)


def _core_here() -> list[str] | None:
    """Folders that give this Python ``torch`` and the full ``mdd_core``, or None when it lacks either."""
    torch_dir, core_dir = _package_parent("torch"), _package_parent("mdd_core")
    if torch_dir is None or core_dir is None or importlib.util.find_spec("mdd_core.pipeline") is None:
        return None
    return list(dict.fromkeys([core_dir, torch_dir]))


_IN_PROCESS: bool | None = None


def in_process_available() -> bool:
    """True when ``torch`` and ``mdd_core.pipeline`` import in this Python (imports them once, then cached)."""
    global _IN_PROCESS
    if _IN_PROCESS is None and _core_here() is None:  # cheap look first: no torch import for nothing
        _IN_PROCESS = False
    if _IN_PROCESS is None:
        try:
            import torch  # noqa: F401

            import mdd_core.pipeline  # noqa: F401

            _IN_PROCESS = True
        except ImportError:
            _IN_PROCESS = False
    return _IN_PROCESS


def resolve_worker_python(configured: str = "") -> tuple[str, dict[str, str]]:
    """The worker's interpreter and extra environment.

    ``configured`` (the preferences' Worker Python) wins; otherwise this very Python, when it
    has ``torch`` and ``mdd_core`` (their folders go on the worker's ``PYTHONPATH``, since a
    bare interpreter does not see Blender's script folders).
    """
    if configured:
        path = os.path.abspath(os.path.expanduser(configured))
        if not os.path.isfile(path):
            raise ModelUnavailableError(f"Worker Python {configured!r}: no such file; set it in the add-on's "
                                        "preferences to the project's .venv/bin/python")  # fmt: skip
        return path, {}
    dirs = _core_here()
    if dirs is None:
        raise ModelUnavailableError(
            "No Python here can run the model: Blender's Python lacks torch or mdd_core. Set 'Worker Python' in "
            "the add-on's preferences to the project's .venv/bin/python (see blender_addon/README.md)"
        )
    extra = os.pathsep.join(dirs + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    return sys.executable, {"PYTHONPATH": extra}


def start_job(request: GenerateRequest, model_dir: str, device: str, python: str = "") -> GenerationJob:
    """Send ``request`` to a (shared, long-lived) worker and return the job without waiting."""
    request.check()
    exe, env = resolve_worker_python(python)
    return GenerationJob(shared_worker(exe, env), prompt=request.prompt, length=request.length,
                         samples=request.samples, scale=request.scale, steps=request.steps, seed=request.seed,
                         model=model_dir or None, device=device_name(device))  # fmt: skip


_PIPELINES: dict[tuple[str, str], object] = {}


def _in_process_fn(model_dir: str, device: str) -> GenerateFn:
    import torch

    from mdd_core.errors import CheckpointError
    from mdd_core.generate import DEFAULT_MODEL
    from mdd_core.pipeline import GenerationCancelled as CoreCancelled
    from mdd_core.pipeline import MDDPipeline

    folder = Path(model_dir) if model_dir else DEFAULT_MODEL
    if not (folder / "model_index.json").is_file():
        what = "the default model is not installed" if not model_dir else "not an MDD pipeline folder"
        raise ModelUnavailableError(f"{folder}: {what} (model_index.json missing); set 'Model folder' in the "
                                    "add-on's preferences")  # fmt: skip
    dev = device_name(device)
    if dev == "cuda" and not torch.cuda.is_available():
        raise ModelUnavailableError(f"device GPU: torch {torch.__version__} in this Python sees no CUDA GPU")

    def generate(prompt, length, samples, scale, steps, seed, callback):
        key = (str(folder.resolve()), dev)
        if key not in _PIPELINES:
            try:
                pipe = MDDPipeline.from_pretrained(folder, device=dev)
            except CheckpointError as err:
                raise ModelUnavailableError(str(err)) from None
            pipe.set_progress_bar_config(disable=True)
            _PIPELINES[key] = pipe
        try:
            out = _PIPELINES[key](prompt, length, samples=samples, scale=scale, steps=steps, seed=seed,
                                  callback=callback)  # fmt: skip
        except CoreCancelled as err:
            raise GenerationCancelled(str(err)) from None
        return out.joints

    return generate


def find_generate_fn(model_dir: str, device: str, *, worker_python: str = "",
                     in_process: bool | None = None) -> GenerateFn:  # fmt: skip
    """The blocking function that generates joints here: in process when possible (``in_process=None``
    decides), else through the worker. Raises ModelUnavailableError when neither can run."""
    if in_process is None:
        in_process = in_process_available()
    if in_process:
        return _in_process_fn(model_dir, device)
    python = worker_python

    def generate(prompt, length, samples, scale, steps, seed, callback):
        request = GenerateRequest(prompt, length, samples, scale, steps, seed)
        return start_job(request, model_dir, device, python).wait(callback)

    return generate


def generate_into_scene(
    scene: bpy.types.Scene,
    request: GenerateRequest,
    generate_fn: GenerateFn,
    *,
    target: bpy.types.Object | None = None,
    keyer: Callable[..., KeyedMotion] = key_motion,
    callback: Callable[..., object] | None = None,
    report: Callable[..., object] | None = None,
) -> KeyedMotion:
    """Generate ``request.samples`` motions and key them onto ``target`` (or a new SMPL-22 rig).

    A new rig is fitted to the generated motions (``posemath.fit_rest_joints``). ``keyer``
    keys them (``keying.key_motion``, or ``retarget.retarget_motion`` for other armatures).
    On any error the rig and the actions made here are removed and the error is raised again.
    """
    request.check()
    joints = generate_fn(request.prompt, request.length, request.samples, request.scale, request.steps,
                         request.seed, callback)  # fmt: skip
    joints = pm.check_joints(joints, name="generated joints")
    if joints.shape[:2] != (request.samples, request.length):
        raise ValueError(
            f"generated joints: expected {request.samples} samples of {request.length} frames, got shape {joints.shape}"
        )
    created = None
    try:
        if target is None:
            created = target = build_rig(scene, pm.fit_rest_joints(joints), name="SMPL22")
        meta = {"seed": request.seed, "scale": request.scale, "steps": request.steps}
        return keyer(target, joints, name=request.prompt, scene=scene, in_place=request.in_place,
                     metadata=meta, report=report)  # fmt: skip
    except BaseException:
        if created is not None:
            arm = created.data
            bpy.data.objects.remove(created)
            bpy.data.armatures.remove(arm)
        raise
