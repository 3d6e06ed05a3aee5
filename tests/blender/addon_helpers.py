"""Helpers shared by the add-on tests (fixture motions, evaluated joints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from blender_addon import posemath as pm

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures" / "humanml3d_repr"
CASES = ("01_walk_turn", "02_turn_in_place", "03_jump", "04_sit_down", "05_crouch_arms_away", "06_tall_walk")


def fixture_motion(case: str) -> np.ndarray:
    """(T, 22, 3) float64, Y up: a case's ``global_positions`` (template bone lengths) or upstream's real joints."""
    data = np.load(FIXTURES / f"{case}.npz")
    key = "joints" if case.startswith("upstream") else "global_positions"
    return data[key].astype(np.float64)


def evaluated_joints(obj, frames) -> np.ndarray:
    """World joint positions (T, 22, 3), Y up, of the armature's evaluated pose at ``frames``."""
    import bpy

    from blender_addon.operators import rig_joints

    return rig_joints(obj, bpy.context.scene, np.asarray(frames))


def hide_libegl(monkeypatch) -> None:
    """Make loading libEGL fail as on a machine without it (the renderer probes it with ctypes)."""
    from blender_addon import render

    real = render.ctypes.CDLL

    def no_egl(name, *a, **k):
        if "EGL" in str(name):
            raise OSError(f"{name}: cannot open shared object file")
        return real(name, *a, **k)

    monkeypatch.setattr(render.ctypes, "CDLL", no_egl)


# A-pose arms (45° down), legs and spine as the T-pose; lengths differ per bone from the motion's.
_DIRS = {
    pm.L_SHOULDER: (1, -1, 0), pm.R_SHOULDER: (-1, -1, 0), pm.L_ELBOW: (1, -1, 0), pm.R_ELBOW: (-1, -1, 0),
    pm.L_WRIST: (1, -1, 0), pm.R_WRIST: (-1, -1, 0),
}  # fmt: skip


def target_rest_y(scale: np.ndarray) -> np.ndarray:
    """A rest (22, 3), Y up, A-pose arms, with the walk fixture's fitted bone lengths times ``scale`` (22,)."""
    lengths = pm.bone_lengths(pm.fit_rest_joints(fixture_motion("01_walk_turn"))) * scale
    p = pm.fit_rest_joints(fixture_motion("01_walk_turn"), lengths=lengths)
    for j, d in _DIRS.items():  # re-pose the arms from the collars down
        chain = [j]
        while pm.PRIMARY_CHILD[chain[-1]] >= 0:
            chain.append(int(pm.PRIMARY_CHILD[chain[-1]]))
        base = p[pm.PARENTS[j]] if j in (pm.L_SHOULDER, pm.R_SHOULDER) else None
        if base is not None:
            pos = base
            for k in chain:
                pos = pos + lengths[k] * np.asarray(d, float) / np.linalg.norm(d)
                p[k] = pos
    return p


def build_target_armature(names: dict[str, str], rest_y: np.ndarray, *, units: float = 1.0, extra: bool = True):
    """An armature with bones ``names[joint]``, connected chains, in ``units`` per metre (object scaled back).

    All pose bones use Euler rotation; ``extra`` adds unmapped bones (a leaf, one between neck and head).
    """
    import bpy

    arm = bpy.data.armatures.new("Target")
    obj = bpy.data.objects.new("Target", arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.scale = (1 / units,) * 3
    obj.location = (0.5, -0.2, 0.0)
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    heads = pm.to_blender(rest_y) * units
    ebs = {}
    for j, joint in enumerate(pm.JOINT_NAMES):
        eb = arm.edit_bones.new(names[joint])
        c = pm.PRIMARY_CHILD[j]
        eb.head = heads[j].tolist()
        eb.tail = (heads[c] if c >= 0 else pm.to_blender(pm.leaf_tail(rest_y, j)) * units).tolist()
        eb.roll = 0.3 * j  # arbitrary rolls
        ebs[j] = eb
    for j, eb in ebs.items():
        if pm.PARENTS[j] >= 0:
            eb.parent = ebs[pm.PARENTS[j]]
            eb.use_connect = bool(pm.PRIMARY_CHILD[pm.PARENTS[j]] == j)
    if extra:  # unmapped bones: a leaf, and one between neck and head
        end = arm.edit_bones.new(names["head"] + "_end")
        top = ebs[pm.HEAD].tail.copy()
        end.head, end.tail, end.parent = top, top + type(top)((0, 0, 0.05 * units)), ebs[pm.HEAD]
        mid = arm.edit_bones.new("neck_mid")
        mid.head, mid.tail, mid.parent = ebs[pm.NECK].head, ebs[pm.HEAD].head, ebs[pm.NECK]
        ebs[pm.HEAD].parent = mid
    bpy.ops.object.mode_set(mode="OBJECT")
    for pb in obj.pose.bones:
        pb.rotation_mode = "XYZ"  # the keyer must switch mapped bones to quaternions
    return obj


class Recorder:
    """Stands in for ``modal.BlenderProgress`` (a no-op in background mode) and the operator's ``report``."""

    def __init__(self) -> None:
        self.updates: list[tuple[float, str]] = []
        self.reports: list[tuple[str, str]] = []
        self.ended = 0

    def update(self, fraction: float, text: str) -> None:
        self.updates.append((fraction, text))

    def end(self) -> None:
        self.ended += 1

    def report(self, level: set[str], message: str) -> None:
        self.reports.append((next(iter(level)), message))


def drive_modal(job, done, rec: Recorder, *, events=(), timeout: float = 60.0):
    """Drive a ModalGeneration as Blender would: the given events, then TIMER ticks until it ends."""
    import time

    import bpy

    from blender_addon import modal

    run = modal.ModalGeneration(job, done, report=rec.report, progress=rec)
    answers = [run.step(bpy.context, e) for e in events]
    deadline = time.monotonic() + timeout
    while answers == [] or answers[-1] in ({"PASS_THROUGH"}, {"RUNNING_MODAL"}):
        assert time.monotonic() < deadline, "generation did not end"
        time.sleep(modal.TIMER_STEP / 2)
        answers.append(run.step(bpy.context, "TIMER"))
    assert modal.active() is None and rec.ended == 1
    return answers


def markers(scene) -> list[tuple[str, int, bool]]:
    """The scene's timeline markers as sorted (name, frame, selected)."""
    return sorted((m.name, m.frame, m.select) for m in scene.timeline_markers)


def scene_snapshot(scene) -> dict:
    """Everything generation may touch: data counts and names, the target's animation (action, slot,
    NLA, rotation modes), the scene's range and its markers. Equal before and after = left as it was."""
    import bpy

    obj = scene.mdd.target
    ad = obj.animation_data if obj is not None else None
    return {
        "counts": (len(bpy.data.objects), len(bpy.data.armatures), len(bpy.data.actions), len(bpy.data.meshes)),
        "actions": sorted(a.name for a in bpy.data.actions),
        "target": obj.name if obj is not None else None,
        "action": ad.action.name if ad is not None and ad.action is not None else None,
        # action slots are 4.4+ (layered actions); 4.2 has none
        "slot": getattr(getattr(ad, "action_slot", None), "identifier", None),
        "tracks": [(t.name, t.mute, [(st.name, st.action.name) for st in t.strips]) for t in ad.nla_tracks]
        if ad is not None else None,
        "modes": [pb.rotation_mode for pb in obj.pose.bones] if obj is not None and obj.pose else None,
        "scene": (scene.frame_start, scene.frame_end, scene.render.fps, scene.frame_current),
        "markers": markers(scene),
    }  # fmt: skip


def unmappable_target(scene):
    """An empty armature (no SMPL or preset bones) made the scene's target: keying onto it must fail."""
    import bpy

    odd = bpy.data.objects.new("Odd", bpy.data.armatures.new("Odd"))
    scene.collection.objects.link(odd)
    scene.mdd.target = odd
    return odd
