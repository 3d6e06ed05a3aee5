"""From a request to keyed samples in the scene, given a generation function.

The request is the project's one ``mdd_core.request.GenerationRequest`` (numpy only, vendored into
the extension): a single prompt is a one-segment request, a timeline (several prompts in sequence)
has several, and both take the same path. The model side is plugged in as ``generate_fn(request,
callback) -> joints (S, T, 22, 3)`` (metres, Y up, 20 fps), or a ``Generated`` (joints and the model's own foot
contacts, which the keyer's foot lock then uses). ``find_generate_fn`` resolves it (SPEC
§13): ``mdd_core.timeline.run_request`` in this process when ``torch`` and ``mdd_core`` import here
(the project's venv with the ``bpy`` module), else a worker process run by the Python set in the
add-on's preferences. ``start_job`` sends the same request to a worker without waiting, for the modal
operator: inside Blender's UI generation always runs in a worker, so the UI never blocks.
``generate_into_scene`` does everything after that and undoes its own changes if any step fails; a
request of several segments also gets a scene marker named after each segment's prompt where it begins.

An edit of a sample (``mdd_core.edit_plan.EditRequest``: regenerate a range, or extend it) takes the same
path: ``generate_fn`` runs ``mdd_core.editing.run_edit`` in process (imported lazily: it needs torch) or
the worker's ``edit`` command, and ``generate_into_scene`` keys the result as a new batch of samples.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from collections.abc import Callable
from pathlib import Path

import bpy
import numpy as np

from mdd_core.edit_plan import EditRequest
from mdd_core.errors import GenerationCancelled
from mdd_core.request import GenerationRequest

from . import posemath as pm
from .keying import KeyedMotion, replace_samples
from .retarget import motion_keyer
from .retarget_math import contacts_from_features, foot_contacts
from .rig import build_rig, remove_rig
from .worker_client import Generated, GenerationJob, shared_worker

__all__ = ["GenerationRequest", "EditRequest", "Request", "ModelUnavailableError", "GenerationCancelled",
           "find_generate_fn", "start_job",
           "resolve_worker_python", "in_process_available", "device_name", "generate_into_scene",
           "GenerateFn", "Generated", "CONTACTS_PROP", "stored_contacts"]  # fmt: skip

Request = GenerationRequest | EditRequest  # a generation, or an edit of a sample's joints
GenerateFn = Callable[[Request, Callable[..., object] | None], np.ndarray | Generated]
CONTACTS_PROP = "mdd_contacts"  # a sample's foot contacts (T * 4 ints, [L ankle, L toe, R ankle, R toe] per frame)
DEVICES = {"CPU": "cpu", "GPU": "cuda", "cpu": "cpu", "cuda": "cuda"}  # preferences' (and torch's) names


class ModelUnavailableError(RuntimeError):
    """No text-to-motion model can be run from here."""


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
                                        "preferences to a Python with mdd-motion installed")  # fmt: skip
        return path, {}
    dirs = _core_here()
    if dirs is None:
        raise ModelUnavailableError(
            "No Python here can run the model: Blender's Python lacks torch or mdd_core. Set 'Worker Python' in "
            "the add-on's preferences to a Python with mdd-motion installed (see blender_addon/README.md)"
        )
    extra = os.pathsep.join(dirs + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    return sys.executable, {"PYTHONPATH": extra}


def start_job(request: Request, model_dir: str, device: str, python: str = "") -> GenerationJob:
    """Send ``request`` to a (shared, long-lived) worker and return the job without waiting."""
    request.check()
    exe, env = resolve_worker_python(python)
    return GenerationJob(shared_worker(exe, env), request, model=model_dir or None, device=device_name(device))


def _in_process_fn(model_dir: str, device: str) -> GenerateFn:
    """``run_request`` (or ``run_edit`` for an ``EditRequest``) on the process-wide cached pipeline; the model
    folder and device are checked now. A generation's result carries the model's contacts (of its features), an
    edit's none."""
    from mdd_core.errors import CheckpointError
    from mdd_core.pipeline import INDEX_NAME, cached_pipeline, torch_device
    from mdd_core.resources import DEFAULT_MODEL_DIR
    from mdd_core.timeline import run_request

    folder = Path(model_dir) if model_dir else DEFAULT_MODEL_DIR
    if not (folder / INDEX_NAME).is_file():
        what = "the default model is not installed" if not model_dir else "not an MDD pipeline folder"
        raise ModelUnavailableError(f"{folder}: {what} (model_index.json missing); set 'Model folder' in the "
                                    "add-on's preferences")  # fmt: skip
    try:
        dev = str(torch_device(device_name(device)))
    except ValueError as err:
        raise ModelUnavailableError(str(err)) from None

    def generate(request: Request, callback: Callable[..., object] | None = None) -> Generated:
        try:
            pipe = cached_pipeline(model_dir or None, dev)
        except CheckpointError as err:
            raise ModelUnavailableError(str(err)) from None
        if isinstance(request, EditRequest):
            from mdd_core.editing import run_edit

            return Generated(run_edit(pipe, request, callback).joints)
        out = run_request(pipe, request, callback)
        return Generated(out.joints, contacts_from_features(out.features, out.joints.shape[1]))

    return generate


def find_generate_fn(model_dir: str, device: str, *, worker_python: str = "",
                     in_process: bool | None = None) -> GenerateFn:  # fmt: skip
    """The blocking ``generate_fn(request, callback) -> Generated``: through the worker when a ``worker_python`` is
    configured (the user chose it: a bad path is an error, not ignored), else in process when possible
    (``in_process=None`` decides), else through a worker on this Python. Raises ModelUnavailableError when
    neither can run."""
    if in_process is None:
        in_process = not worker_python and in_process_available()
    if worker_python:
        resolve_worker_python(worker_python)  # a missing file fails here, before anything is built
    if in_process:
        return _in_process_fn(model_dir, device)

    def generate(request: Request, callback: Callable[..., object] | None = None) -> Generated:
        job = start_job(request, model_dir, device, worker_python)
        job.wait(callback)
        # the worker laid the segments out otherwise: do not guess
        if isinstance(request, GenerationRequest) and job.segment_starts != request.starts:
            raise ValueError(f"segments: the worker's start at frames {job.segment_starts}, expected {request.starts}")
        return job.result

    return generate


def stored_contacts(act: bpy.types.Action | None, frames: int) -> np.ndarray | None:
    """The foot contacts (``frames``, 4) bool a sample was keyed with (``CONTACTS_PROP``), or None."""
    flags = act.get(CONTACTS_PROP) if act is not None else None
    if flags is None or len(flags) != frames * 4:
        return None
    return np.array(flags, dtype=bool).reshape(frames, 4)


def _edit_contacts(request: EditRequest, joints: np.ndarray, in_place: bool) -> np.ndarray | None:
    """An edit's contacts (S, T, 4): the edited sample's own (the model's) on the frames it keeps, so that the
    foot lock keys them as before, and those of the motion on the frames the model made (an edit has no
    features); None when the sample has none stored (imported joints; keyed by an older add-on)."""
    source = bpy.data.actions.get(request.source) if request.source else None
    kept = stored_contacts(source, request.clip_frames)
    if kept is None:
        return None
    a, b = request.range
    shift = request.frames - request.clip_frames  # an extension's new frames
    out = foot_contacts(pm.in_place(joints) if in_place else joints, toes=True)  # as retarget_motion finds them
    out[:, :a] = kept[:a]
    out[:, b:] = kept[b - shift:]
    return out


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
    keyer: Callable[..., KeyedMotion] | None = None,
    callback: Callable[..., object] | None = None,
    report: Callable[..., object] | None = None,
    in_place: bool = False,
    replace: bool = False,
    proxy_mesh: bool = False,
) -> KeyedMotion:
    """Generate ``request.samples`` motions and key them onto ``target`` (or a new SMPL-22 rig).

    A new rig is fitted to the generated motions (``posemath.fit_rest_joints``), with a proxy body when
    ``proxy_mesh`` (``rig.build_rig``). ``keyer`` keys them
    (default ``retarget.motion_keyer()``: ``keying.key_motion`` for SMPL-22 rigs, ``retarget.retarget_motion`` for
    other armatures); when ``generate_fn`` gives the model's contacts (a ``Generated``) they go to it as
    ``contacts=``, for its foot lock; a request of several
    segments also gets a scene marker at each segment's first frame. On any error the rig, the markers
    and the actions made here are removed and the error is raised again.

    ``replace``: once the new samples are keyed, the samples this add-on keyed on ``target`` before
    are removed (``keying.replace_samples``); until then, and on any failure, they stay as they were.

    An ``EditRequest``'s samples are keyed the same way, its ``describe()`` in their ``mdd_edit_*`` properties.
    The contacts given are stored on each sample (``CONTACTS_PROP``); an edit without its own keeps those of the
    sample it edits on the frames it keeps (``_edit_contacts``), so the foot lock keys those frames as before.
    """
    request.check()
    out = generate_fn(request, callback)
    joints, contacts = (out.joints, out.contacts) if isinstance(out, Generated) else (out, None)
    joints = pm.check_joints(joints, name="generated joints")
    if joints.shape[:2] != (request.samples, request.frames):
        raise ValueError(
            f"generated joints: expected {request.samples} samples of {request.frames} frames, got shape {joints.shape}"
        )
    if contacts is None and isinstance(request, EditRequest):
        contacts = _edit_contacts(request, joints, in_place)
    if contacts is not None:
        contacts = np.asarray(contacts, dtype=bool)
        if contacts.shape != joints.shape[:2] + (4,):
            raise ValueError(f"contacts: expected shape {joints.shape[:2] + (4,)}, got {contacts.shape}")
    created = None
    markers: list = []
    try:
        if target is None:
            created = target = build_rig(scene, pm.fit_rest_joints(joints), name="SMPL22", proxy_mesh=proxy_mesh)
        meta = {"seed": request.seed, "scale": request.scale, "steps": request.steps}
        if isinstance(request, EditRequest):
            meta.update(request.describe())
        if request.markers:
            meta.update(segment_prompts=request.prompts, segment_starts=request.starts,
                        segment_frames=[n for _, n in request.segments])  # fmt: skip
            markers = _add_markers(scene, request.markers, frame_start=1)  # key_motion's first frame
        extra = {} if contacts is None else {"contacts": contacts}
        keyed = (keyer or motion_keyer())(target, joints, name=request.name, scene=scene, in_place=in_place,
                                          metadata=meta, report=report, **extra)  # fmt: skip
        for act, flags in zip(keyed.actions, contacts if contacts is not None else (), strict=False):
            act[CONTACTS_PROP] = flags.astype(np.int32).ravel().tolist()  # for an edit of this sample
    except BaseException:
        for marker in reversed(markers):
            scene.timeline_markers.remove(marker)
        if created is not None:
            remove_rig(created)  # its proxy body too
        raise
    if replace and created is None:
        removed = replace_samples(keyed)
        if removed and report is not None:
            report({"INFO"}, f"Replaced {len(removed)} earlier sample(s) on {keyed.obj.name!r}")
    return keyed
