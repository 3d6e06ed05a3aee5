"""From a prompt to keyed samples in the scene, given a generation function.

The model side is plugged in as ``generate_fn(prompt, length, samples, scale, steps,
seed, callback) -> joints (S, T, 22, 3)`` (metres, Y up, 20 fps), the argument names of
``MDDPipeline.__call__`` (STYLE §1). ``find_generate_fn`` resolves it (SPEC §13): the
pipeline in this process when ``torch`` and ``mdd_core`` import here (the project's venv
with the ``bpy`` module), else a worker process run by the Python set in the add-on's
preferences. ``start_job`` starts the same worker request without waiting, for the modal
operator: inside Blender's UI generation always runs in a worker, so the UI never blocks.
``generate_into_scene`` does everything after that and undoes its own changes if any step fails.

A timeline (several prompts in sequence, ``mdd_core.timeline``) is a ``TimelineRequest``: the
same path with ``timeline_fn(segments, samples, scale, steps, seed, overlap, callback) -> joints``
(``find_timeline_fn``; ``segments`` as ``[(prompt, seconds), ...]``), one action per sample over
the whole timeline, and a scene marker named after each segment's prompt where it begins.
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
from .worker_client import GenerationCancelled, GenerationJob, TimelineJob, shared_worker

__all__ = ["GenerateRequest", "TimelineRequest", "ModelUnavailableError", "GenerationCancelled", "find_generate_fn",
           "find_timeline_fn", "start_job", "resolve_worker_python", "in_process_available", "device_name",
           "generate_into_scene", "GenerateFn", "MAX_TIMELINE_FRAMES"]  # fmt: skip

GenerateFn = Callable[..., np.ndarray]
FPS = 20
MIN_FRAMES, MAX_FRAMES, FRAMES_PER_TOKEN = 40, 196, 4
MAX_TIMELINE_FRAMES = 600 * FPS  # mdd_core.timeline.MAX_TIMELINE_SECONDS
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

    @property
    def name(self) -> str:
        """What the actions are named after."""
        return self.prompt

    @property
    def markers(self) -> list[tuple[str, int]]:
        """(name, first frame - 1) of each scene marker to add: none for one prompt."""
        return []

    def run(self, generate_fn: GenerateFn, callback: Callable[..., object] | None = None) -> np.ndarray:
        """Call ``generate_fn(prompt, length, samples, scale, steps, seed, callback)``."""
        return generate_fn(self.prompt, self.length, self.samples, self.scale, self.steps, self.seed, callback)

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


@dataclass(frozen=True)
class TimelineRequest:
    """Prompts in sequence: ``segments`` = ``((prompt, frames), ...)``, frames at 20 fps (>= 40, multiples of 4)."""

    segments: tuple[tuple[str, int], ...]
    samples: int = 1
    scale: float | None = 4.0
    steps: int | None = 100
    seed: int = 0
    in_place: bool = False
    overlap: int | None = None  # tokens fixed at each window's start; None: mdd_core.timeline's default

    @property
    def length(self) -> int:
        """The whole timeline, in frames."""
        return sum(frames for _, frames in self.segments)

    @property
    def starts(self) -> list[int]:
        """First frame of each segment (0 first)."""
        return [int(x) for x in np.cumsum([0] + [f for _, f in self.segments])[:-1]]

    @property
    def seconds(self) -> list[tuple[str, float]]:
        """The segments as ``mdd_core.timeline`` takes them: (prompt, seconds)."""
        return [(prompt.strip(), frames / FPS) for prompt, frames in self.segments]

    @property
    def name(self) -> str:
        return " > ".join(prompt.strip() for prompt, _ in self.segments)

    @property
    def markers(self) -> list[tuple[str, int]]:
        return [(prompt.strip(), start) for (prompt, _), start in zip(self.segments, self.starts, strict=True)]

    def run(self, timeline_fn: GenerateFn, callback: Callable[..., object] | None = None) -> np.ndarray:
        """Call ``timeline_fn(segments, samples, scale, steps, seed, overlap, callback)``."""
        return timeline_fn(self.seconds, self.samples, self.scale, self.steps, self.seed, self.overlap, callback)

    def check(self) -> None:
        if not self.segments:
            raise ValueError("timeline: add at least one segment (prompt and seconds)")
        for i, (prompt, frames) in enumerate(self.segments):
            where = f"timeline segment {i + 1} ({prompt.strip()[:40]!r})"
            if not prompt.strip():
                raise ValueError(f"timeline segment {i + 1}: the prompt is empty")
            if frames < MIN_FRAMES or frames % FRAMES_PER_TOKEN:
                raise ValueError(f"{where}: {frames} frames; expected at least {MIN_FRAMES} and a multiple of "
                                 f"{FRAMES_PER_TOKEN}")  # fmt: skip
        if self.length > MAX_TIMELINE_FRAMES:
            raise ValueError(f"timeline: {self.length / FPS:g} s in all; at most {MAX_TIMELINE_FRAMES / FPS:g} s")
        if self.overlap is not None and not 0 <= self.overlap <= 39:
            raise ValueError(f"overlap: {self.overlap} tokens; expected 0..39")
        GenerateRequest(self.segments[0][0], MIN_FRAMES, self.samples, self.scale, self.steps, self.seed).check()


Request = GenerateRequest | TimelineRequest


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


def start_job(request: Request, model_dir: str, device: str, python: str = "") -> GenerationJob:
    """Send ``request`` to a (shared, long-lived) worker and return the job without waiting."""
    request.check()
    exe, env = resolve_worker_python(python)
    if isinstance(request, TimelineRequest):
        return TimelineJob(shared_worker(exe, env), segments=request.seconds, samples=request.samples,
                           scale=request.scale, steps=request.steps, seed=request.seed, overlap=request.overlap,
                           model=model_dir or None, device=device_name(device))  # fmt: skip
    return GenerationJob(shared_worker(exe, env), prompt=request.prompt, length=request.length,
                         samples=request.samples, scale=request.scale, steps=request.steps, seed=request.seed,
                         model=model_dir or None, device=device_name(device))  # fmt: skip


_PIPELINES: dict[tuple[str, str], object] = {}


def _in_process_pipeline(model_dir: str, device: str) -> Callable[[], object]:
    """Checks the model folder and device now; returns what loads the pipeline (once, then cached)."""
    import torch

    from mdd_core.errors import CheckpointError
    from mdd_core.generate import DEFAULT_MODEL
    from mdd_core.pipeline import MDDPipeline

    folder = Path(model_dir) if model_dir else DEFAULT_MODEL
    if not (folder / "model_index.json").is_file():
        what = "the default model is not installed" if not model_dir else "not an MDD pipeline folder"
        raise ModelUnavailableError(f"{folder}: {what} (model_index.json missing); set 'Model folder' in the "
                                    "add-on's preferences")  # fmt: skip
    dev = device_name(device)
    if dev == "cuda" and not torch.cuda.is_available():
        raise ModelUnavailableError(f"device GPU: torch {torch.__version__} in this Python sees no CUDA GPU")

    def load():
        key = (str(folder.resolve()), dev)
        if key not in _PIPELINES:
            try:
                pipe = MDDPipeline.from_pretrained(folder, device=dev)
            except CheckpointError as err:
                raise ModelUnavailableError(str(err)) from None
            pipe.set_progress_bar_config(disable=True)
            _PIPELINES[key] = pipe
        return _PIPELINES[key]

    return load


def _in_process_fn(model_dir: str, device: str) -> GenerateFn:
    from mdd_core.pipeline import GenerationCancelled as CoreCancelled

    load = _in_process_pipeline(model_dir, device)

    def generate(prompt, length, samples, scale, steps, seed, callback):
        try:
            out = load()(prompt, length, samples=samples, scale=scale, steps=steps, seed=seed, callback=callback)
        except CoreCancelled as err:
            raise GenerationCancelled(str(err)) from None
        return out.joints

    return generate


def _in_process_timeline_fn(model_dir: str, device: str) -> GenerateFn:
    from mdd_core.pipeline import GenerationCancelled as CoreCancelled
    from mdd_core.timeline import DEFAULT_OVERLAP_TOKENS, generate_timeline

    load = _in_process_pipeline(model_dir, device)

    def timeline(segments, samples, scale, steps, seed, overlap, callback):
        overlap = DEFAULT_OVERLAP_TOKENS if overlap is None else overlap
        try:
            out = generate_timeline(load(), segments, samples=samples, scale=scale, steps=steps, seed=seed,
                                    overlap_tokens=overlap, callback=callback)  # fmt: skip
        except CoreCancelled as err:
            raise GenerationCancelled(str(err)) from None
        return out.joints

    return timeline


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


def _frames(segments: list[tuple[str, float]]) -> tuple[tuple[str, int], ...]:
    return tuple((prompt, int(round(seconds * FPS))) for prompt, seconds in segments)


def find_timeline_fn(model_dir: str, device: str, *, worker_python: str = "",
                     in_process: bool | None = None) -> GenerateFn:  # fmt: skip
    """``find_generate_fn`` for timelines: ``timeline_fn(segments, samples, scale, steps, seed, overlap,
    callback) -> joints (S, T, 22, 3)``, ``segments`` = ``[(prompt, seconds), ...]``."""
    if in_process is None:
        in_process = in_process_available()
    if in_process:
        return _in_process_timeline_fn(model_dir, device)
    python = worker_python

    def timeline(segments, samples, scale, steps, seed, overlap, callback):
        request = TimelineRequest(_frames(segments), samples, scale, steps, seed, overlap=overlap)
        job = start_job(request, model_dir, device, python)
        joints = job.wait(callback)
        if job.segment_starts != request.starts:  # the worker laid the segments out otherwise: do not guess
            raise ValueError(f"timeline: the worker's segments start at frames {job.segment_starts}, "
                             f"expected {request.starts}")  # fmt: skip
        return joints

    return timeline


def _add_markers(scene: bpy.types.Scene, markers: list[tuple[str, int]], frame_start: int) -> list:
    """Scene markers named after each segment's prompt at its first frame; an identical one is not doubled."""
    have = {(m.name, m.frame) for m in scene.timeline_markers}
    made = []
    for name, start in markers:
        key = (name[:63], frame_start + start)  # Blender keeps 63 characters of a name
        if key not in have:
            have.add(key)
            made.append(scene.timeline_markers.new(key[0], frame=key[1]))
    return made


def generate_into_scene(
    scene: bpy.types.Scene,
    request: Request,
    generate_fn: GenerateFn,
    *,
    target: bpy.types.Object | None = None,
    keyer: Callable[..., KeyedMotion] = key_motion,
    callback: Callable[..., object] | None = None,
    report: Callable[..., object] | None = None,
) -> KeyedMotion:
    """Generate ``request.samples`` motions and key them onto ``target`` (or a new SMPL-22 rig).

    ``generate_fn`` is a generation function for a ``GenerateRequest``, a timeline function for a
    ``TimelineRequest`` (the module docstring). A new rig is fitted to the generated motions
    (``posemath.fit_rest_joints``). ``keyer`` keys them (``keying.key_motion``, or
    ``retarget.retarget_motion`` for other armatures); a timeline also gets a scene marker at each
    segment's first frame. On any error the rig, the markers and the actions made here are removed
    and the error is raised again.
    """
    request.check()
    joints = request.run(generate_fn, callback)
    joints = pm.check_joints(joints, name="generated joints")
    if joints.shape[:2] != (request.samples, request.length):
        raise ValueError(
            f"generated joints: expected {request.samples} samples of {request.length} frames, got shape {joints.shape}"
        )
    created = None
    markers: list = []
    try:
        if target is None:
            created = target = build_rig(scene, pm.fit_rest_joints(joints), name="SMPL22")
        meta = {"seed": request.seed, "scale": request.scale, "steps": request.steps}
        if isinstance(request, TimelineRequest):
            meta.update(segment_prompts=[p for p, _ in request.markers], segment_starts=request.starts,
                        segment_frames=[f for _, f in request.segments])  # fmt: skip
            markers = _add_markers(scene, request.markers, frame_start=1)  # key_motion's first frame
        return keyer(target, joints, name=request.name, scene=scene, in_place=request.in_place,
                     metadata=meta, report=report)  # fmt: skip
    except BaseException:
        for marker in reversed(markers):
            scene.timeline_markers.remove(marker)
        if created is not None:
            from .rig import remove_rig  # also removes a proxy mesh, should one be added

            remove_rig(created)
        raise
