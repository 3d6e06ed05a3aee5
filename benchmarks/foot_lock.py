"""Foot skating before and after retargeting with the add-on's foot lock, measured on Blender's evaluated pose.

    .venv/bin/python benchmarks/foot_lock.py [--cmu 8] [--slide 1.3] [--generated 20] [--json out.json]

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

``--generated N`` adds N motions of the embedded default model (``MDDPipeline.from_pretrained()``:
``PROMPTS``, walks, runs and turns, seed = index, ``--frames`` long, the model's default steps;
cached as ``.npy`` in ``outputs/foot_lock_generated``), retargeted onto the Mixamo-like rig and onto
the add-on's SMPL-22 rig (template proportions: the lock against the generated motion's own skating).
Each gets a third retarget, ``model lock``, with the model's predicted contacts (the features' last
four columns). For each lock, ``leg °`` is the mean angle between its thighs and shins and those
without the lock (which follow the motion's directions exactly): the leg error the lock costs.

    .venv/bin/python benchmarks/foot_lock.py --cmu 8 --generated 20 --json outputs/foot_lock.json

``--panel N`` instead goes the panel's own way: ``PROMPTS[i]`` with seed ``i`` (``--frames``, ``--steps``) through
``generate.find_generate_fn`` (in process, the default model) and ``generate.generate_into_scene`` with
``retarget.motion_keyer`` (foot lock on), keyed once with the model's contacts (what the panel does now) and once
with the joints only (the motion's contacts, as before), and once with foot lock off; on the Mixamo-like rig and
the add-on's SMPL-22 rig (which the panel keys exactly, without the lock: the same three times).

    .venv/bin/python benchmarks/foot_lock.py --no-fixtures --panel 10

``--characters N`` runs the ``--generated`` comparison (no lock, lock, model lock) with N generated motions on
every real character of ``tests/blender/real_characters.py`` whose file is in ``$MDD_CHARACTERS``:

    MDD_CHARACTERS=<folder> .venv/bin/python benchmarks/foot_lock.py --no-fixtures --characters 20
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import bpy  # noqa: E402

from blender_addon import bone_names as bn  # noqa: E402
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
        eb = arm.edit_bones.new(PREFIX + bn.PRESETS["MIXAMO"][joint])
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


def evaluated_joints(obj: bpy.types.Object, frames: range, names: list[str] | None = None) -> np.ndarray:
    """Heads of the mapped bones (T, 22, 3) in Blender's evaluated pose, Y-up metres relative to ``obj``'s location.

    ``names``: the bones in SMPL order (default: the Mixamo rig's)."""
    scene = bpy.context.scene
    names = names or [PREFIX + bn.PRESETS["MIXAMO"][j] for j in pm.JOINT_NAMES]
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


_LEG_BONES = (pm.L_KNEE, pm.R_KNEE, pm.L_ANKLE, pm.R_ANKLE)  # thighs and shins: the segments ending there


def leg_error_deg(got: np.ndarray, plain: np.ndarray) -> float:
    """Mean angle (degrees) between the thighs and shins of ``got`` and ``plain`` (T, 22, 3), over frames.

    Without the lock the retarget follows the motion's bone directions exactly (``tests/blender/test_retarget.py``),
    so against ``plain`` this is the leg error the lock costs."""
    def dirs(p: np.ndarray) -> np.ndarray:
        d = p[:, list(_LEG_BONES)] - p[:, [pm.PARENTS[j] for j in _LEG_BONES]]
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    cos = np.clip(np.sum(dirs(got) * dirs(plain), axis=-1), -1.0, 1.0)
    return float(np.degrees(np.arccos(cos)).mean())


def hip_jump_m(got: np.ndarray, plain: np.ndarray) -> float:
    """Largest per-frame change of the pelvis offset that the lock adds (m): 0 when it leaves the hips alone."""
    off = got[:, pm.PELVIS] - plain[:, pm.PELVIS]
    return float(np.linalg.norm(np.diff(off, axis=0), axis=-1).max()) if len(off) > 1 else 0.0


def measure_clip(obj: bpy.types.Object, joints: np.ndarray, name: str = "clip", *, contacts: np.ndarray | None = None,
                 names: list[str] | None = None, mapping: dict[str, str] | None = None) -> dict[str, object]:
    """Skating of ``joints`` and of its retargets onto ``obj`` without and with foot lock (the module docstring).

    ``contacts`` (T, 4), the model's own, adds a ``model lock`` retarget using them; ``names``/``mapping``
    are the rig's bones in SMPL order / SMPL joint -> bone (default: the Mixamo rig's, the preset)."""
    joints = pm.check_joints(joints)[0]
    row: dict[str, object] = {"clip": name, "frames": len(joints), "source": _skating(joints)}
    runs = [("no lock", False, None), ("lock", True, None)]
    if contacts is not None:
        runs.append(("model lock", True, contacts))
    plain = None
    for key, lock, given in runs:
        start = time.perf_counter()
        retarget.retarget_motion(obj, joints, name=f"{name} {key}", foot_lock=lock, contacts=given, mapping=mapping)
        row[{"no lock": "retarget_plain_s", "lock": "retarget_s"}.get(key, "retarget_model_s")] = \
            time.perf_counter() - start  # fmt: skip
        got = evaluated_joints(obj, range(1, len(joints) + 1), names)
        row[key] = _skating(got)
        if plain is None:
            plain = got
        else:
            row[key].update(leg_deg=leg_error_deg(got, plain), hip_jump_m=hip_jump_m(got, plain))
    row["pinned"] = float(rm.foot_contacts(joints, toes=True).any(axis=-1).mean())
    if contacts is not None:
        row["model pinned"] = float(np.asarray(contacts).any(axis=-1).mean())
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


# Locomotion prompts for ``--generated``: walks, runs and turns, the motions whose feet should stay put.
PROMPTS = (
    "a person walks forward", "a person walks forward slowly", "a man walks briskly forward",
    "a person walks in a circle", "a person walks forward then turns around and walks back",
    "a person walks backwards", "a person walks forward and turns left", "a person walks to the right",
    "a person jogs forward", "a person runs forward", "a person runs in a circle", "a person turns around",
    "a person turns right and walks away", "a person walks diagonally to the left", "a person strolls casually",
    "a person walks sideways to the left", "a person runs and then stops", "a person marches forward",
    "a person walks forward with long strides", "a person walks around in a zigzag",
)  # fmt: skip
GENERATED = ROOT / "outputs" / "foot_lock_generated"


def generated_motions(n: int, *, frames: int = 160, steps: int | None = None,
                      cache: Path = GENERATED) -> list[tuple[str, np.ndarray, np.ndarray]]:  # fmt: skip
    """(name, joints (T, 22, 3), model contacts (T, 4) bool) of ``n`` motions of the embedded default model.

    Motion ``i`` is ``PROMPTS[i % 20]`` with seed ``i``, ``frames`` long, at the model's default steps
    (``steps``: fewer). Cached in ``cache`` as ``.npy`` (joints, and the features' last four columns)."""
    cache.mkdir(parents=True, exist_ok=True)
    tag = f"f{frames}_s{steps or 'default'}"
    out, missing = [], []
    for i in range(n):
        prompt = PROMPTS[i % len(PROMPTS)]
        stem = cache / f"{i:02d}_{tag}"
        if (stem.parent / f"{stem.name}_joints.npy").is_file():
            out.append((i, prompt, np.load(f"{stem}_joints.npy"), np.load(f"{stem}_contacts.npy")))
        else:
            missing.append((i, prompt))
    if missing:
        import torch

        from mdd_core.pipeline import MDDPipeline

        torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
        pipe = MDDPipeline.from_pretrained()
        for i, prompt in missing:
            res = pipe(prompt, frames=frames, seed=i, steps=steps)
            features, joints = res.motion(0)
            contacts = rm.contacts_from_features(features, len(joints))
            stem = cache / f"{i:02d}_{tag}"
            np.save(f"{stem}_joints.npy", joints.astype(np.float32))
            np.save(f"{stem}_contacts.npy", contacts)
            out.append((i, prompt, joints, contacts))
    out.sort(key=lambda r: r[0])
    return [(f"{i:02d} {prompt}", np.asarray(j, dtype=np.float64), np.asarray(c, dtype=bool))
            for i, prompt, j, c in out]  # fmt: skip


def smpl_rig() -> tuple[bpy.types.Object, dict[str, str]]:
    """The add-on's SMPL-22 rig at the template (the generated motions' own proportions), mapped joint -> bone."""
    from blender_addon.rig import build_rig

    return build_rig(bpy.context.scene), {j: j for j in pm.JOINT_NAMES}


def _generated_table(rows: list[dict[str, object]]) -> str:
    keys = ("source", "no lock", "lock", "model lock")
    head = ("| clip | rig | pinned: motion | model | skating: source | no lock | lock | model lock | "
            "slid m: source | no lock | lock | model lock | leg °: lock | model lock |\n"
            "| --- | --- |" + " ---: |" * 12)  # fmt: skip
    lines = [head]

    def line(label: str, rig: str, pin: tuple[float, float] | None, get: Callable[[str, str], float]) -> str:
        cells = [f"{get(k, 'ratio'):.3f}" for k in keys] + [f"{get(k, 'slid_m'):.2f}" for k in keys]
        cells += [f"{get(k, 'leg_deg'):.1f}" for k in ("lock", "model lock")]
        pins = " | " if pin is None else f"{pin[0]:.2f} | {pin[1]:.2f}"
        return f"| {label} | {rig} | {pins} | " + " | ".join(cells) + " |"

    for r in rows:
        lines.append(line(r["clip"], r["rig"], (r["pinned"], r["model pinned"]), lambda k, m, r=r: r[k][m]))
    for rig in dict.fromkeys(r["rig"] for r in rows):
        sel = [r for r in rows if r["rig"] == rig]
        lines.append(line(f"**mean of {len(sel)}**", rig, None, lambda k, m, s=sel: np.mean([r[k][m] for r in s])))
        lines.append(line("**worst clip** (per column)", rig, None, lambda k, m, s=sel: np.max([r[k][m] for r in s])))
    for rig in dict.fromkeys(r["rig"] for r in rows):  # the lock against no lock, clip by clip
        sel = [r for r in rows if r["rig"] == rig]
        for key in ("lock", "model lock"):
            delta, clip = max((r[key]["ratio"] - r["no lock"]["ratio"], r["clip"]) for r in sel)
            worse = sum(r[key]["ratio"] > r["no lock"]["ratio"] for r in sel)
            jump = max(r[key]["hip_jump_m"] for r in sel)
            lines.append(f"\n{rig}, {key}: skating above no lock on {worse} of {len(sel)} clips (largest: "
                         f"{delta:+.3f}, {clip!r}); hips moved by the lock at most {jump * 1000:.2f} mm per frame")
    return "\n".join(lines)


def measure_generated(n: int, *, frames: int = 160, steps: int | None = None) -> list[dict[str, object]]:
    """``measure_clip`` rows of ``n`` generated motions on the Mixamo-like rig and on the SMPL-22 rig."""
    motions = generated_motions(n, frames=frames, steps=steps)
    rows = []
    mixamo = mixamo_rig(target_rest(), name="MixamoGen")
    smpl, smpl_map = smpl_rig()
    for rig, obj, mapping in (("mixamo", mixamo, None), ("smpl22", smpl, smpl_map)):
        names = None if mapping is None else [mapping[j] for j in pm.JOINT_NAMES]
        for name, joints, contacts in motions:
            row = measure_clip(obj, joints, name, contacts=contacts, names=names, mapping=mapping)
            rows.append({"rig": rig, "input": "generated", **row})
            for act in list(bpy.data.actions):
                bpy.data.actions.remove(act)
    return rows


def measure_characters(n: int, *, frames: int = 160, steps: int | None = None,
                       only: list[str] | None = None) -> list[dict[str, object]]:  # fmt: skip
    """``measure_clip`` rows of ``n`` generated motions on each real character of ``tests/blender/real_characters``
    found in ``$MDD_CHARACTERS`` (imported at its importer's defaults, mapped as batch ``--target`` maps it);
    ``only``: just these keys."""
    sys.path.insert(0, str(ROOT / "tests" / "blender"))
    import real_characters as rc

    from blender_addon import sparse_rig

    motions = generated_motions(n, frames=frames, steps=steps)
    rows = []
    for c in rc.CHARACTERS:
        path = rc.path_of(c)
        if path is None or c.refused or (only and c.key not in only):
            continue
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = rc.import_character(path)
        mapping = rc.character_mapping(c, obj, path)
        full, _ = sparse_rig.sparse_mapping(obj, mapping)
        names = []  # a virtual joint (no bone) is read at its nearest real ancestor: skating looks at the feet
        for j in range(pm.NUM_JOINTS):
            while pm.JOINT_NAMES[j] not in full:
                j = int(pm.PARENTS[j])
            names.append(full[pm.JOINT_NAMES[j]])
        for name, joints, contacts in motions:
            row = measure_clip(obj, joints, name, contacts=contacts, names=names, mapping=mapping)
            rows.append({"rig": c.key, "input": "generated", **row})
            for act in list(bpy.data.actions):
                bpy.data.actions.remove(act)
        print(f"{c.key}: done", file=sys.stderr, flush=True)
    return rows


def measure_panel(n: int, *, frames: int = 160, steps: int | None = None) -> list[dict[str, object]]:
    """Skating of ``n`` motions keyed through the panel's path (the module docstring), with and without the model's
    contacts."""
    from blender_addon import generate
    from blender_addon.rig import build_rig

    fn = generate.find_generate_fn("", "CPU", in_process=True)
    scene = bpy.context.scene
    rigs = (("mixamo", mixamo_rig(target_rest(), name="MixamoPanel"), None),
            ("smpl22", build_rig(scene, name="SMPL22"), list(pm.JOINT_NAMES)))  # fmt: skip
    rows = []
    for i in range(n):
        request = generate.GenerationRequest(((PROMPTS[i % len(PROMPTS)], frames),), seed=i, steps=steps)
        start = time.perf_counter()
        out = fn(request, None)
        took = time.perf_counter() - start
        for rig, obj, names in rigs:
            row: dict[str, object] = {"clip": f"{i:02d} {request.prompts[0]}", "rig": rig, "generate_s": took,
                                      "model pinned": float(out.contacts.any(axis=-1).mean())}  # fmt: skip
            for key, lock, result in (("no lock", False, out.joints), ("lock", True, out.joints),
                                      ("model lock", True, out)):  # fmt: skip
                generate.generate_into_scene(scene, request, lambda *_, r=result: r, target=obj,
                                             keyer=retarget.motion_keyer(foot_lock=lock))  # fmt: skip
                row[key] = _skating(evaluated_joints(obj, range(1, frames + 1), names))
            rows.append(row)
            print(f"{row['clip']} {rig}: " + ", ".join(f"{k} {row[k]['ratio']:.3f}" for k in ("no lock", "lock",
                  "model lock")) + f" (generated in {took:.0f} s)", flush=True)  # fmt: skip
            for act in list(bpy.data.actions):
                bpy.data.actions.remove(act)
    for rig in dict.fromkeys(r["rig"] for r in rows):
        sel = [r for r in rows if r["rig"] == rig]
        print(f"mean of {len(sel)} on {rig}: " + ", ".join(
            f"{k} {np.mean([r[k]['ratio'] for r in sel]):.3f} (worst {np.max([r[k]['ratio'] for r in sel]):.3f}, "
            f"slid {np.mean([r[k]['slid_m'] for r in sel]):.2f} m)" for k in ("no lock", "lock", "model lock")))
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cmu", type=int, default=8, help="CMU walking clips to add when the corpus exists")
    parser.add_argument("--slide", type=float, default=1.3, help="root speed-up of the sliding inputs")
    parser.add_argument("--generated", type=int, default=0, help="also N motions of the default model (cached)")
    parser.add_argument("--panel", type=int, default=0, help="N motions through the panel's path (module docstring)")
    parser.add_argument("--characters", type=int, default=0,
                        help="N generated motions on each real character in $MDD_CHARACTERS (module docstring)")
    parser.add_argument("--character", action="append", default=[], help="--characters: only this key (repeatable)")
    parser.add_argument("--frames", type=int, default=160, help="length of the generated motions")
    parser.add_argument("--steps", type=int, default=None, help="diffusion steps (default: the model's)")
    parser.add_argument("--no-fixtures", action="store_true", help="only the generated motions")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    rows = []
    if not args.no_fixtures:
        obj = mixamo_rig(target_rest())
        for name, joints in clips(args.cmu).items():
            for kind, motion in (("as is", joints), ("sliding", sliding(joints, args.slide))):
                rows.append({"input": kind, **measure_clip(obj, motion, name)})
                for act in list(bpy.data.actions):  # keep the file small: one clip's actions at a time
                    bpy.data.actions.remove(act)
        print(f"Target: Mixamo names, proportions {', '.join(f'{f:g}' for f in PROPORTIONS.values())} "
              f"(thighs, shins, feet, spine, arms); root scale = leg length ratio; sliding = root x{args.slide:g}")
        print(_table(rows))
    if args.generated:
        gen = measure_generated(args.generated, frames=args.frames, steps=args.steps)
        print(f"\nGenerated: {args.generated} motions of the default model, {args.frames} frames, "
              f"seeds 0..{args.generated - 1}; lock = contacts of the motion, model lock = the model's own")
        print(_generated_table(gen))
        rows += gen
    if args.panel:
        rows += measure_panel(args.panel, frames=args.frames, steps=args.steps)
    if args.characters:
        chars = measure_characters(args.characters, frames=args.frames, steps=args.steps, only=args.character)
        print(f"\nReal characters ($MDD_CHARACTERS): {args.characters} generated motions each, {args.frames} frames")
        print(_generated_table(chars))
        rows += chars
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
