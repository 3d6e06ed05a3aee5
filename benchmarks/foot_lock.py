"""Foot skating before and after retargeting with the add-on's foot lock, measured on Blender's evaluated pose.

    .venv/bin/python benchmarks/foot_lock.py [--cmu 8] [--slide 1.3] [--json out.json]

Target: a Mixamo-named armature ("mixamorig:Hips", ...; built in centimetres, object scale 0.01)
whose proportions differ from SMPL's template: thighs x1.25, shins x1.15, feet x1.1, spine x0.9,
arms x1.05. Motions (metres, Y up, 20 fps):

* ``upstream_012314``: real HumanML3D joints (``tests/fixtures/humanml3d_repr``);
* ``01_walk_turn``, ``06_tall_walk``: the fixtures' walks (template bone lengths);
* the first ``--cmu`` CMU clips of ``outputs/corpus/cmu`` captioned as walking, when that corpus exists.

Each clip is measured as it is and "sliding": its root path sped up by ``--slide`` about the first
frame (the whole body moves with the root), the way a generated root outruns the steps, so the feet
slide while in contact. For each, ``physics.foot_skating`` (GMD's ratio: toe below 5 cm moving more
than 2.5 cm per frame; heights from the clip's lowest foot joint, since the target's feet do not sit
where SMPL's do) on:

* ``source``: the input joints;
* ``no lock``: retargeted with ``foot_lock=False``;
* ``lock``: retargeted with ``foot_lock=True``;

the retargeted joints being the mapped bones' heads of Blender's evaluated pose (``frame_set`` per
frame), mapped back to Y-up metres relative to the armature object. Also the slid distance while
skating (m, summed over the clip) and the share of frames the lock pinned (either foot).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from blender_addon import posemath as pm  # noqa: E402
from blender_addon import retarget  # noqa: E402
from blender_addon import retarget_math as rm  # noqa: E402
from blender_addon.rig import template_rest_joints  # noqa: E402
from mdd_core.evaluation.physics import foot_skating  # noqa: E402

FIXTURES = ROOT / "tests" / "fixtures" / "humanml3d_repr"
CMU = ROOT / "outputs" / "corpus" / "cmu"
PREFIX = "mixamorig:"
# Segment-length factors of the target (per SMPL joint: the segment from its parent).
PROPORTIONS = {
    (pm.L_KNEE, pm.R_KNEE): 1.25, (pm.L_ANKLE, pm.R_ANKLE): 1.15, (pm.L_FOOT, pm.R_FOOT): 1.1,
    (pm.SPINE1, pm.SPINE2, pm.SPINE3, pm.NECK): 0.9,
    (pm.L_SHOULDER, pm.R_SHOULDER, pm.L_ELBOW, pm.R_ELBOW, pm.L_WRIST, pm.R_WRIST): 1.05,
}  # fmt: skip


def target_rest(proportions: dict[tuple[int, ...], float] = PROPORTIONS) -> np.ndarray:
    """The target's T-pose (22, 3), Y up: the template's segment lengths times ``proportions``."""
    lengths = pm.bone_lengths(template_rest_joints())
    for joints, factor in proportions.items():
        lengths[list(joints)] *= factor
    return pm.tpose_rest_joints(lengths)


def mixamo_rig(rest_y: np.ndarray, *, units: float = 100.0, name: str = "Mixamo") -> bpy.types.Object:
    """An armature with Mixamo bone names at ``rest_y`` (metres), built in ``units`` per metre (object scaled back)."""
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    bpy.context.scene.collection.objects.link(obj)
    obj.scale = (1 / units,) * 3
    bpy.context.view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    heads = pm.to_blender(rest_y) * units
    bones = []
    for j, joint in enumerate(pm.JOINT_NAMES):
        eb = arm.edit_bones.new(PREFIX + rm.PRESETS["MIXAMO"][joint])
        child = int(pm.PRIMARY_CHILD[j])
        eb.head = heads[j].tolist()
        eb.tail = (heads[child] if child >= 0 else pm.to_blender(pm.leaf_tail(rest_y, j)) * units).tolist()
        bones.append(eb)
    for j, eb in enumerate(bones):
        if pm.PARENTS[j] >= 0:
            eb.parent = bones[pm.PARENTS[j]]
            eb.use_connect = bool(pm.PRIMARY_CHILD[pm.PARENTS[j]] == j)
    bpy.ops.object.mode_set(mode="OBJECT")
    return obj


def evaluated_joints(obj: bpy.types.Object, frames: range) -> np.ndarray:
    """Heads of the mapped bones (T, 22, 3) in Blender's evaluated pose, Y-up metres relative to ``obj``'s location."""
    scene = bpy.context.scene
    names = [PREFIX + rm.PRESETS["MIXAMO"][j] for j in pm.JOINT_NAMES]
    out = np.zeros((len(frames), pm.NUM_JOINTS, 3))
    for t, f in enumerate(frames):
        scene.frame_set(int(f))
        ob = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        mw = np.array(ob.matrix_world)
        out[t] = np.array([ob.pose.bones[n].head for n in names]) @ mw[:3, :3].T
    return pm.from_blender(out)


def sliding(joints: np.ndarray, factor: float) -> np.ndarray:
    """``joints`` with the root's horizontal path scaled by ``factor`` about the first frame (the body follows)."""
    out = np.array(joints, dtype=np.float64)
    extra = (out[:, pm.PELVIS, [0, 2]] - out[0, pm.PELVIS, [0, 2]]) * (factor - 1)
    out[:, :, 0] += extra[:, None, 0]
    out[:, :, 2] += extra[:, None, 1]
    return out


def _skating(joints: np.ndarray) -> dict[str, float]:
    r = foot_skating(joints, floor="lowest")
    return {"ratio": r.ratio, "slid_m": r.total_distance_m}


def measure_clip(obj: bpy.types.Object, joints: np.ndarray, name: str = "clip") -> dict[str, object]:
    """Skating of ``joints`` and of its retargets onto ``obj`` without and with foot lock (the module docstring)."""
    joints = pm.check_joints(joints)[0]
    row: dict[str, object] = {"clip": name, "frames": len(joints), "source": _skating(joints)}
    for lock in (False, True):
        start = time.perf_counter()
        retarget.retarget_motion(obj, joints, name=f"{name} lock={lock}", foot_lock=lock)
        row["retarget_s" if lock else "retarget_plain_s"] = time.perf_counter() - start
        row["lock" if lock else "no lock"] = _skating(evaluated_joints(obj, range(1, len(joints) + 1)))
    row["pinned"] = float(rm.foot_contacts(joints).any(axis=-1).mean())
    return row


def clips(cmu: int) -> dict[str, np.ndarray]:
    """The fixtures' real and walking motions, and up to ``cmu`` CMU walks when the corpus is there."""
    out = {"upstream_012314": np.load(FIXTURES / "upstream_012314.npz")["joints"].astype(np.float64)}
    for case in ("01_walk_turn", "06_tall_walk"):
        out[case] = np.load(FIXTURES / f"{case}.npz")["global_positions"].astype(np.float64)
    captions = CMU / "captions.tsv"
    if cmu and captions.is_file():
        walks = []
        for line in captions.read_text(encoding="utf-8").splitlines()[1:]:
            clip, _, _, caption = line.split("\t", 3)
            if " walks" in caption and not clip.startswith("M") and clip not in walks:
                walks.append(clip)
        for clip in walks[:cmu]:
            motion = np.load(CMU / "new_joints" / f"{clip}.npy").astype(np.float64)
            if len(motion) >= 40:
                out[f"cmu {clip}"] = motion
    return out


def _table(rows: list[dict[str, object]]) -> str:
    head = ("| clip | input | frames | pinned | skating: source | no lock | lock | slid m: source | no lock | lock |\n"
            "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")  # fmt: skip
    lines = [head]
    for r in rows:
        s, n, k = r["source"], r["no lock"], r["lock"]
        lines.append(f"| {r['clip']} | {r['input']} | {r['frames']} | {r['pinned']:.2f} | {s['ratio']:.3f} | "
                     f"{n['ratio']:.3f} | {k['ratio']:.3f} | {s['slid_m']:.2f} | {n['slid_m']:.2f} | "
                     f"{k['slid_m']:.2f} |")  # fmt: skip
    for kind in ("as is", "sliding"):
        sel = [r for r in rows if r["input"] == kind]
        if sel:
            mean = {key: np.mean([r[key]["ratio"] for r in sel]) for key in ("source", "no lock", "lock")}
            lines.append(f"| **mean of {len(sel)}** | {kind} | | | {mean['source']:.3f} | {mean['no lock']:.3f} | "
                         f"{mean['lock']:.3f} | | | |")  # fmt: skip
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cmu", type=int, default=8, help="CMU walking clips to add when the corpus exists")
    parser.add_argument("--slide", type=float, default=1.3, help="root speed-up of the sliding inputs")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = mixamo_rig(target_rest())
    rows = []
    for name, joints in clips(args.cmu).items():
        for kind, motion in (("as is", joints), ("sliding", sliding(joints, args.slide))):
            rows.append({"input": kind, **measure_clip(obj, motion, name)})
            for act in list(bpy.data.actions):  # keep the file small: one clip's actions at a time
                bpy.data.actions.remove(act)
    print(f"Target: Mixamo names, proportions {', '.join(f'{f:g}' for f in PROPORTIONS.values())} "
          f"(thighs, shins, feet, spine, arms); root scale = leg length ratio; sliding = root x{args.slide:g}")
    print(_table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
