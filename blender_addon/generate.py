"""From a prompt to keyed samples in the scene, given a generation function.

The model side is plugged in as ``generate_fn(prompt, length, samples, scale, steps,
seed, callback) -> joints (S, T, 22, 3)`` (metres, Y up, 20 fps), the argument names of
``MDDPipeline.__call__`` (STYLE §1). ``find_generate_fn`` is where the in-process
pipeline and the worker process (SPEC §13) will be resolved; until a pipeline exists it
says so plainly. ``generate_into_scene`` does everything after that and undoes its own
changes if any step fails.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import bpy
import numpy as np

from . import posemath as pm
from .keying import KeyedMotion, key_motion
from .rig import build_rig

__all__ = ["GenerateRequest", "ModelUnavailableError", "find_generate_fn", "generate_into_scene", "GenerateFn"]

GenerateFn = Callable[..., np.ndarray]


class ModelUnavailableError(RuntimeError):
    """No text-to-motion model can be run from here."""


@dataclass(frozen=True)
class GenerateRequest:
    prompt: str
    length: int  # frames at 20 fps, 40..196, a multiple of 4
    samples: int = 1
    scale: float = 4.0
    steps: int = 100
    seed: int = 0
    in_place: bool = False

    def check(self) -> None:
        if not self.prompt.strip():
            raise ValueError("prompt: must not be empty")
        if not (40 <= self.length <= 196 and self.length % 4 == 0):
            raise ValueError(f"length: {self.length} frames; expected 40..196 and a multiple of 4")
        if self.samples < 1:
            raise ValueError(f"samples: {self.samples}; expected at least 1")
        if not 1 <= self.steps <= 100:
            raise ValueError(f"steps: {self.steps}; expected 1..100")
        if self.scale < 0:
            raise ValueError(f"scale: {self.scale}; expected >= 0")


def find_generate_fn(model_dir: str, device: str) -> GenerateFn:
    """The function that generates joints for this installation.

    Raises ModelUnavailableError: the MDD pipeline and its worker are not part of the
    add-on yet, so there is nothing to run.
    """
    where = f" (model folder: {model_dir!r})" if model_dir else ""
    raise ModelUnavailableError(
        f"No MDD model is available yet{where}: generation needs the MDD pipeline, which this "
        "add-on cannot run yet. Keying, rigs and export work: use 'Import joints' with a .npy of joints."
    )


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
