"""Keying speed: the add-on's bulk path against per-frame ``keyframe_insert``, same process.

    .venv/bin/python benchmarks/blender_keying.py [--samples 10] [--frames 196] [--repeats 3]

Motion: the ``06_tall_walk`` fixture (template bone lengths) turned about the vertical
axis once per sample, keyed on a rig fitted to it, so every sample has 91 channels
(pelvis location + 22 quaternions). Cases, each timed ``--repeats`` times (median, min):

* ``keyframe_insert``: per frame, set each pose bone and call ``keyframe_insert`` (one
  call keys a bone's 4 quaternion channels), keytype GENERATED; the baseline. Its values
  are solved before the timer starts.
* ``foreach_set + update``: the plain bulk path of BLENDER.md §5 (``fcurves.new``,
  ``keyframe_points.add``, ``foreach_set`` co/interpolation/type, ``fc.update()``).
* ``write_motion``: the add-on's writer on the same solved values (actions, slots, NLA
  tracks, keys copied from template curves, values written with one ``foreach_set``,
  no ``update()``); ``exact_handles`` also writes the handles.
* ``key_motion``: solving and writing, the add-on's whole call; ``solve_motion`` alone.

Cases are interleaved, repeat by repeat, so machine load hits them alike.
Channel values of ``key_motion`` and ``keyframe_insert`` are compared at the end.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import bpy  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402

FIXTURE = Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "humanml3d_repr" / "06_tall_walk.npz"


def _motion(samples: int, frames: int) -> np.ndarray:
    base = np.load(FIXTURE)["global_positions"].astype(np.float64)
    base = np.concatenate([base] * (frames // len(base) + 1))[:frames]
    out = []
    for s in range(samples):
        a = 2 * np.pi * s / samples
        rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        out.append(base @ rot.T)
    return np.stack(out)


def _clear_actions() -> None:
    for act in list(bpy.data.actions):
        bpy.data.actions.remove(act)


def _per_frame(obj: bpy.types.Object, pose: pm.PoseChannels) -> None:
    ad = obj.animation_data or obj.animation_data_create()
    pbs = [obj.pose.bones[n] for n in pm.JOINT_NAMES]
    n_samples, n_frames = pose.quaternions.shape[:2]
    for s in range(n_samples):
        ad.action = bpy.data.actions.new(f"insert [{s}]")
        q, loc = pose.quaternions[s].tolist(), pose.root_location[s].tolist()
        for t in range(n_frames):
            f = 1 + t
            pbs[0].location = loc[t]
            pbs[0].keyframe_insert("location", frame=f, keytype="GENERATED")
            for j, pb in enumerate(pbs):
                pb.rotation_quaternion = q[t][j]
                pb.keyframe_insert("rotation_quaternion", frame=f, keytype="GENERATED")
    ad.action = None


def _foreach_update(obj: bpy.types.Object, pose: pm.PoseChannels) -> None:
    n_samples, n_frames = pose.quaternions.shape[:2]
    co = np.empty((n_frames, 2), np.float32)
    co[:, 0] = np.arange(1, n_frames + 1)
    lin, gen = np.full(n_frames, 1, np.int32), np.full(n_frames, 5, np.int32)
    for s in range(n_samples):
        act = bpy.data.actions.new(f"plain [{s}]")
        if keying.LAYERED:
            slot = act.slots.new(id_type="OBJECT", name=obj.name)
            bag = act.layers.new("Layer").strips.new(type="KEYFRAME").channelbag(slot, ensure=True)
        for path, idx, grp, vals in keying._channels(pose, s, []):
            if keying.LAYERED:
                fc = bag.fcurves.new(path, index=idx, group_name=grp)
            else:
                fc = act.fcurves.new(path, index=idx, action_group=grp)
            kp = fc.keyframe_points
            kp.add(n_frames)
            co[:, 1] = vals
            kp.foreach_set("co", co.ravel())
            kp.foreach_set("interpolation", lin)
            kp.foreach_set("type", gen)
            fc.update()


def _time_round_robin(cases: dict[str, object], repeats: int) -> dict[str, list[float]]:
    """Each case ``repeats`` times, interleaved so that machine load drifts hit all cases alike."""
    out: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, fn in cases.items():
            _clear_actions()
            t0 = time.perf_counter()
            fn()
            out[name].append(time.perf_counter() - t0)
    return out


def _values(act: bpy.types.Action) -> dict[tuple[str, int], np.ndarray]:
    bag = act.layers[0].strips[0].channelbag(act.slots[0]) if keying.LAYERED else act
    out = {}
    for fc in bag.fcurves:
        co = np.empty(2 * len(fc.keyframe_points), np.float32)
        fc.keyframe_points.foreach_get("co", co)
        out[(fc.data_path, fc.array_index)] = co[1::2]
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=10)
    ap.add_argument("--frames", type=int, default=196)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    joints = _motion(args.samples, args.frames)
    obj = rig.build_rig(scene, pm.fit_rest_joints(joints))
    rest = rig.rest_pose_of(obj)
    pose = pm.solve_pose(keying._armature_space(obj, joints, rest), rest)
    channels = 91
    assert all(len(keying._channels(pose, s, [])) == channels for s in range(args.samples))
    keys = args.samples * args.frames * channels

    def bulk(exact_handles: bool = False) -> None:
        obj.animation_data_clear()
        keying.key_motion(obj, joints, name="bulk", exact_handles=exact_handles)

    def write(exact_handles: bool = False) -> None:
        obj.animation_data_clear()
        keying.write_motion(obj, solved, name="bulk", exact_handles=exact_handles)

    solved = keying.solve_motion(obj, joints)
    cases = {
        "keyframe_insert": lambda: _per_frame(obj, pose),
        "foreach_set + update": lambda: _foreach_update(obj, pose),
        "write_motion": write,
        "write_motion exact_handles": lambda: write(True),
        "key_motion (solve + write)": bulk,
        "solve_motion (numpy)": lambda: keying.solve_motion(obj, joints),
    }
    times = _time_round_robin(cases, args.repeats)
    base = statistics.median(times["keyframe_insert"])
    print(f"bpy {bpy.app.version_string}: {args.samples} samples x {args.frames} frames x {channels} channels "
          f"= {keys} keys, {args.repeats} repeats")  # fmt: skip
    print(f"{'case':34s} {'median s':>9s} {'min s':>8s} {'ratio':>7s}")
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"{name:34s} {med:9.4f} {min(ts):8.4f} {base / med:6.1f}x")

    _clear_actions()
    _per_frame(obj, pose)
    ref = {a.name: _values(a) for a in bpy.data.actions}
    obj.animation_data_clear()
    keyed = keying.key_motion(obj, joints, name="bulk")
    diff = max(np.abs(_values(keyed.actions[s])[k] - v).max()
               for s in range(args.samples) for k, v in ref[f"insert [{s}]"].items())  # fmt: skip
    print(f"max |key_motion - keyframe_insert| over all keys: {diff:.2e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
