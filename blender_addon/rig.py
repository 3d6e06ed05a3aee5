"""Build an SMPL-22 armature and read any SMPL-22 armature's rest for the solver.

Bones are named after the joints (``mdd_core.skeleton.SMPL22_JOINT_NAMES``): head = joint,
tail = primary child (pelvis -> spine1, spine3 -> neck), leaf bones (feet, head, wrists)
continue their incoming segment. Bones are unconnected, so only their rotations (and the
root's location) need keys. Rolls are fixed by a hint (forward for vertical bones, up
for the others), so every bone's twist axis is well defined.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import bpy
import numpy as np

from . import posemath as pm

__all__ = ["template_rest_joints", "build_rig", "remove_rig", "proxy_meshes", "proxy_pieces", "figure_scale",
           "rest_pose_of", "is_smpl_rig", "RIG_TAG", "PROXY_TAG"]  # fmt: skip

RIG_TAG = "mdd_smpl22"  # ID property on rigs this add-on builds
PROXY_TAG = "mdd_proxy"  # ID property on the proxy body mesh of such a rig


def template_file() -> Path:
    """The skeleton template, found as ``mdd_core.representation`` finds it (``mdd_core.resources``).

    Read here rather than through ``mdd_core.representation``, which needs scipy: Blender's own
    Python has only numpy, and the add-on's zip carries just ``mdd_core.skeleton``, ``mdd_core.resources``
    and this file.
    """
    from mdd_core.resources import skeleton_template

    return skeleton_template("t2m")


def template_rest_joints() -> np.ndarray:
    """The project's skeleton template as a T-pose (22, 3), Y up: its bone lengths, T-pose directions."""
    path = template_file()
    try:
        joints = np.asarray(json.loads(path.read_text(encoding="utf-8"))["rest_joints"], dtype=np.float64)
    except (OSError, ValueError, KeyError) as err:
        raise FileNotFoundError(f"{path}: the skeleton template is missing or unreadable ({err})") from None
    return pm.tpose_rest_joints(pm.bone_lengths(pm.check_joints(joints[None], name=str(path))[0, 0]))


def _roll_hint(direction: np.ndarray) -> np.ndarray:
    """Where a bone's local Z should point (Blender axes): forward (-Y) for vertical bones, else up (+Z)."""
    return np.array([0.0, -1.0, 0.0]) if abs(direction[2]) > 0.7 else np.array([0.0, 0.0, 1.0])


def build_rig(
    scene: bpy.types.Scene,
    rest_joints: np.ndarray | None = None,
    *,
    name: str = "SMPL22",
    collection: bpy.types.Collection | None = None,
    report: Callable[..., object] | None = None,
    proxy_mesh: bool = False,
) -> bpy.types.Object:
    """A new armature object with SMPL-22 bones at ``rest_joints`` ((22, 3), Y up, metres).

    ``rest_joints=None`` uses the skeleton template (``template_rest_joints``). The object is
    linked to ``collection`` (default: the scene's master collection). The active object
    and mode are restored afterwards; on an error nothing new is left in ``bpy.data``.
    ``proxy_mesh=True`` adds a skinned mannequin body sized from the rest (:func:`proxy_meshes`), so the rig
    shows in renders; remove the rig with :func:`remove_rig`, which takes the mesh with it.
    """
    rest_y = template_rest_joints() if rest_joints is None else np.asarray(rest_joints, dtype=np.float64)
    if rest_y.shape != (pm.NUM_JOINTS, 3) or not np.isfinite(rest_y).all():
        raise ValueError(f"rest_joints: expected a finite (22, 3) array, got shape {rest_y.shape}")
    if np.any(pm.bone_lengths(rest_y)[1:] < 1e-4):
        raise ValueError("rest_joints: some bones are shorter than 0.1 mm")
    heads = pm.to_blender(rest_y)
    view_layer = bpy.context.view_layer
    prev_active = view_layer.objects.active
    prev_mode = bpy.context.object.mode if bpy.context.object else "OBJECT"
    if prev_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    arm = bpy.data.armatures.new(name)
    obj = bpy.data.objects.new(name, arm)
    try:
        (collection or scene.collection).objects.link(obj)
        view_layer.objects.active = obj
        bpy.ops.object.mode_set(mode="EDIT")
        ebs = []
        for j, bone_name in enumerate(pm.JOINT_NAMES):
            eb = arm.edit_bones.new(bone_name)
            child = int(pm.PRIMARY_CHILD[j])
            tail = heads[child] if child >= 0 else pm.to_blender(pm.leaf_tail(rest_y, j))
            eb.head, eb.tail = heads[j].tolist(), tail.tolist()
            eb.align_roll(_roll_hint((tail - heads[j]) / np.linalg.norm(tail - heads[j])).tolist())
            ebs.append(eb)
        for j, eb in enumerate(ebs):
            if pm.PARENTS[j] >= 0:
                eb.parent = ebs[pm.PARENTS[j]]
                eb.use_connect = False
        bpy.ops.object.mode_set(mode="OBJECT")
        for pb in obj.pose.bones:
            pb.rotation_mode = "QUATERNION"
        arm.display_type = "STICK"
        obj[RIG_TAG] = 1
        if proxy_mesh:
            _add_proxy_mesh(obj, collection or scene.collection)
    except BaseException:
        if obj.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        remove_rig(obj)
        view_layer.objects.active = prev_active
        raise
    view_layer.objects.active = prev_active if prev_active is not None else obj
    if prev_mode != "OBJECT" and view_layer.objects.active is not None:
        bpy.ops.object.mode_set(mode=prev_mode)
    if report is not None:
        report({"INFO"}, f"Built SMPL-22 rig {obj.name!r}")
    return obj


def proxy_meshes(obj: bpy.types.Object) -> list[bpy.types.Object]:
    """The proxy body meshes :func:`build_rig` parented to ``obj``."""
    return [c for c in obj.children if c.type == "MESH" and c.get(PROXY_TAG)]


def remove_rig(obj: bpy.types.Object) -> None:
    """Remove a rig built here: its proxy meshes (objects and mesh data), the object and its armature."""
    for child in proxy_meshes(obj):
        mesh = child.data
        bpy.data.objects.remove(child)
        if mesh is not None and mesh.users == 0:
            bpy.data.meshes.remove(mesh)
    arm = obj.data
    bpy.data.objects.remove(obj)
    if arm is not None and arm.users == 0:
        bpy.data.armatures.remove(arm)


# -- the proxy body ------------------------------------------------------------------------------------
#
# A mannequin made of closed, smooth-shaded pieces sized from the rig's rest: lengths follow the bones,
# girths follow the figure's scale ``s`` (its ankle-to-head chain over the template's, 1.475 m, so the
# template gets an adult of about 1.75 m). Each limb piece is a tapered capsule rigidly weighted to its bone
# (the rounded ends overlap at the joints like a mannequin's); the torso is one piece from the crotch to the
# base of the neck, its rings weighted to pelvis/spine1/spine2/spine3 with a linear blend across each
# spine joint (4 cm, less where joints are closer); the head is an ellipsoid above the head joint, leant
# back 20 degrees; the feet are flat blocks whose soles lie level when the ankle bone points down to the
# ball of the foot as it does standing (HumanML3D's ankles stand ~6 cm above the toes' joint). The
# template rig measures (benchmarks/proxy_body.py): stature 1.75 m, head 22.5 cm (12.9 %), hips 35 cm,
# waist 33 cm, thigh 14.6 cm, shin 9.9 cm, upper arm 9.6 cm, forearm 6.7 cm across.

_TEMPLATE_CHAIN = 1.475  # ankle-knee-hip-pelvis-spine-neck-head chain of the template rest (metres)
_SIDES = 16  # vertices around a limb piece
_TORSO_SIDES = 24
_CAP_RINGS = 4  # latitude rings in each rounded end
_HEAD_LEAN = np.radians(20.0)


@dataclass(frozen=True)
class _Piece:
    """One closed shell of the proxy body: vertices (armature space), faces, and per-vertex bone weights."""

    name: str
    bones: tuple[str, ...]
    verts: np.ndarray  # (n, 3)
    faces: list[tuple[int, ...]]
    weights: np.ndarray  # (n, len(bones)), rows sum to 1


def _lathe(centers: np.ndarray, ru: np.ndarray, rv: np.ndarray, u: np.ndarray, v: np.ndarray,
           poles: tuple[np.ndarray, np.ndarray], sides: int) -> tuple[np.ndarray, list[tuple[int, ...]]]:  # fmt: skip
    """A closed shell: elliptical rings (``centers`` + ru cos a u + rv sin a v) between two poles.

    ``u x v`` must point from the first pole to the last, so the faces wind outward.
    """
    a = 2 * np.pi * np.arange(sides) / sides
    rings = centers[:, None] + ru[:, None, None] * np.cos(a)[None, :, None] * u + \
        rv[:, None, None] * np.sin(a)[None, :, None] * v
    verts = np.concatenate([poles[0][None], rings.reshape(-1, 3), poles[1][None]])
    n = len(centers)

    def at(i: int, k: int) -> int:
        return 1 + i * sides + k % sides

    top = len(verts) - 1
    faces: list[tuple[int, ...]] = [(at(0, k + 1), at(0, k), 0) for k in range(sides)]
    for i in range(n - 1):
        faces += [(at(i, k), at(i, k + 1), at(i + 1, k + 1), at(i + 1, k)) for k in range(sides)]
    faces += [(at(n - 1, k), at(n - 1, k + 1), top) for k in range(sides)]
    return verts, faces


def _capsule(origin: np.ndarray, axis: np.ndarray, u: np.ndarray, v: np.ndarray, start: float, end: float,
             profile: list[tuple[float, float, float]], cap: tuple[float, float], *,
             lift: tuple[float, float] = (0.0, 0.0), sides: int = _SIDES) -> tuple[np.ndarray, list]:  # fmt: skip
    """A tapered capsule along ``axis`` from ``start`` to ``end`` (metres from ``origin``), rounded ends.

    ``profile``: (t, ru, rv) half-widths along u and v at fractions t of the way (t from 0 to 1, rising);
    ``cap``: the rounded ends' lengths; ``lift``: the centre line's offset along u at start and end.
    """
    prof = np.asarray(profile, dtype=np.float64)
    hs, rus, rvs = [], [], []
    phi = np.pi / 2 * np.arange(1, _CAP_RINGS) / _CAP_RINGS
    for p in phi:  # the start's rounded end, from its pole outward
        hs.append(start - cap[0] * np.cos(p))
        rus.append(prof[0, 1] * np.sin(p))
        rvs.append(prof[0, 2] * np.sin(p))
    ts = np.union1d(prof[:, 0], np.linspace(0.0, 1.0, 6)) if end > start else prof[:1, 0]
    for t in ts:  # the keypoints and a few rings between them
        hs.append(start + t * (end - start))
        rus.append(np.interp(t, prof[:, 0], prof[:, 1]))
        rvs.append(np.interp(t, prof[:, 0], prof[:, 2]))
    for p in phi[::-1]:
        hs.append(end + cap[1] * np.cos(p))
        rus.append(prof[-1, 1] * np.sin(p))
        rvs.append(prof[-1, 2] * np.sin(p))
    h = np.asarray(hs)
    lifts = np.interp(h, [start, end], lift)
    centers = origin + h[:, None] * axis + lifts[:, None] * u
    poles = (origin + (start - cap[0]) * axis + lift[0] * u, origin + (end + cap[1]) * axis + lift[1] * u)
    return _lathe(centers, np.asarray(rus), np.asarray(rvs), u, v, poles, sides)


def _smooth_interp(x: np.ndarray, xp: np.ndarray, fp: np.ndarray, sigma: float) -> np.ndarray:
    """``np.interp(x, xp, fp)`` with its kinks rounded: the polyline blurred by a Gaussian of ``sigma``."""
    fine = np.linspace(xp[0], xp[-1], 400)
    f = np.interp(fine, xp, fp)
    k = np.exp(-0.5 * ((fine[:, None] - fine[None]) / sigma) ** 2)
    return np.interp(x, fine, (k @ f) / k.sum(axis=1))


def _unit3(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x)


def figure_scale(heads: np.ndarray) -> float:
    """The figure's girth scale: its ankle-to-head chain (mean of the legs) over the template's (1.475 m)."""
    j = {n: heads[i] for i, n in enumerate(pm.JOINT_NAMES)}

    def chain(*names: str) -> float:
        return float(sum(np.linalg.norm(j[b] - j[a]) for a, b in zip(names, names[1:], strict=False)))

    legs = 0.5 * (chain("L_ankle", "L_knee", "L_hip") + chain("R_ankle", "R_knee", "R_hip"))
    return (legs + chain("pelvis", "spine1", "spine2", "spine3", "neck", "head")) / _TEMPLATE_CHAIN


def _proxy_pieces(mats: np.ndarray, tails: np.ndarray) -> list[_Piece]:
    """The proxy body's pieces for a rest given as the bones' ``matrix_local`` (22, 4, 4) and tails (22, 3)."""
    heads = mats[:, :3, 3]
    idx = {n: i for i, n in enumerate(pm.JOINT_NAMES)}
    J = {n: heads[i] for n, i in idx.items()}  # noqa: N806
    s = figure_scale(heads)
    left = J["L_hip"] - J["R_hip"]
    up = _unit3(J["neck"] - J["pelvis"])
    left = _unit3(left - left.dot(up) * up)
    back = np.cross(up, left)  # (left, back, up) right-handed; Blender's -Y forward gives back = +Y
    pieces: list[_Piece] = []

    def add(name: str, bone: str, shell: tuple[np.ndarray, list]) -> None:
        verts, faces = shell
        pieces.append(_Piece(name, (bone,), verts, faces, np.ones((len(verts), 1))))

    def frame(bone: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v, axis) of a bone: its local Z, X, Y (Z x X = Y)."""
        m = mats[idx[bone], :3, :3]
        return m[:, 2], m[:, 0], m[:, 1]

    # torso: rings perpendicular to pelvis->neck, centred on the spine, at heights along ``up``
    z = {n: float((J[n] - J["pelvis"]).dot(up)) for n in ("pelvis", "spine1", "spine2", "spine3", "neck")}
    z_hip = float(0.5 * (J["L_hip"] + J["R_hip"] - 2 * J["pelvis"]).dot(up))
    z_sh = float(0.5 * (J["L_shoulder"] + J["R_shoulder"] - 2 * J["pelvis"]).dot(up))
    hip_half = 0.5 * float(np.linalg.norm(J["L_hip"] - J["R_hip"]))
    sh_half = 0.5 * float(np.linalg.norm(J["L_shoulder"] - J["R_shoulder"]))
    hw = max(hip_half + 0.075 * s, 0.165 * s)  # half-widths: hips, waist, chest
    ww = 0.85 * hw
    cw = float(np.clip(sh_half - 0.05 * s, 0.14 * s, 0.19 * s))
    z_crotch = z_hip - 0.07 * s
    z_waist = z["spine1"] + 0.4 * (z["spine2"] - z["spine1"])
    z_top = max(z_sh + 0.07 * s, z["neck"] - 0.01 * s)  # up to the neck joint: the neck turns inside it
    rows = [  # (height, half-width, half-depth)
        (z_crotch, 0.45 * hw, 0.07 * s), (z_crotch + 0.03 * s, 0.85 * hw, 0.095 * s), (z_hip, hw, 0.11 * s),
        (z_hip + 0.07 * s, 0.97 * hw, 0.105 * s), (z_waist, ww, 0.095 * s), (z_sh - 0.08 * s, cw, 0.12 * s),
        (z_sh, cw, 0.11 * s), (z_sh + 0.03 * s, 0.93 * cw, 0.1 * s), (z_sh + 0.06 * s, 0.72 * cw, 0.08 * s),
        (z_top - 0.02 * s, 0.45 * cw, 0.065 * s), (z_top, 0.3 * cw, 0.05 * s),
    ]  # fmt: skip
    hgt = np.maximum.accumulate(np.array([r[0] for r in rows]) + 1e-4 * s * np.arange(len(rows)))
    spine = ("pelvis", "spine1", "spine2", "spine3", "neck")
    zs = np.array([z[n] for n in spine])
    off = np.array([J[n] - J["pelvis"] - z[n] * up for n in spine])  # the spine's sideways/forward offsets

    def centre(h: np.ndarray) -> np.ndarray:
        o = np.stack([np.interp(h, zs, off[:, k]) for k in range(3)], axis=-1)
        return J["pelvis"] + h[:, None] * up + o

    cuts = zs[1:4]  # spine1, spine2, spine3: where one bone's rings hand over to the next
    gaps = np.diff(np.r_[zs[0], cuts, zs[4]])
    band = np.array([min(0.04 * s, 0.45 * gaps[k], 0.45 * gaps[k + 1]) for k in range(3)])
    # rings at the profile's heights, at each hand-over's ends and middle (every spine bone gets some), between
    dense = np.union1d(hgt, np.r_[cuts - band, cuts, cuts + band])
    dense = dense[(dense >= hgt[0]) & (dense <= hgt[-1])]
    dense = np.union1d(dense, 0.5 * (dense[1:] + dense[:-1]))
    ctr = centre(dense)
    poles = tuple(centre(np.array([h]))[0] for h in (hgt[0] - 0.02 * s, hgt[-1] + 0.01 * s))
    widths = [_smooth_interp(dense, hgt, np.array([r[k] for r in rows]), 0.02 * s) for k in (1, 2)]
    verts, faces = _lathe(ctr, widths[0], widths[1], left, back, poles, _TORSO_SIDES)
    vz = (verts - J["pelvis"]) @ up
    t = np.clip((vz[:, None] - cuts + band) / (2 * band), 0.0, 1.0)  # (n, 3): share of the upper bone
    t = np.c_[np.ones(len(vz)), t, np.zeros(len(vz))]
    pieces.append(_Piece("torso", spine[:4], verts, faces, t[:, :4] - t[:, 1:]))

    # neck and head
    u, v, ax = frame("neck")
    neck_len = float(np.linalg.norm(J["head"] - J["neck"]))
    add("neck", "neck", _capsule(J["neck"], ax, u, v, -0.01 * s, neck_len, [(0, 0.056 * s, 0.06 * s),
                                 (1, 0.05 * s, 0.05 * s)], (0.04 * s, 0.04 * s)))  # fmt: skip
    # the head: an ellipsoid above the head joint, leant back by _HEAD_LEAN, as HumanML3D's heads stand
    # (their head joint is ~30 degrees ahead of the neck's: upright there is the rest's leaning forward)
    u, v, ax = frame("head")  # u: forward or backward for a vertical bone (the roll hint)
    fwd = u if u.dot(back) < 0 else -u
    lean_ax = np.cos(_HEAD_LEAN) * ax - np.sin(_HEAD_LEAN) * fwd
    lean_fwd = np.cos(_HEAD_LEAN) * fwd + np.sin(_HEAD_LEAN) * ax
    c = J["head"] + 0.075 * s * lean_ax + 0.015 * s * lean_fwd
    add("head", "head", _capsule(c, lean_ax, lean_fwd, np.cross(lean_ax, lean_fwd), 0.0, 0.0,
                                 [(0, 0.098 * s, 0.078 * s)], (0.115 * s, 0.115 * s), sides=20))  # fmt: skip

    for side in ("L", "R"):
        def seg(bone: str) -> tuple[np.ndarray, np.ndarray, float]:
            i = idx[bone]
            return heads[i], tails[i], float(np.linalg.norm(tails[i] - heads[i]))

        h, _, length = seg(f"{side}_collar")
        u, v, ax = frame(f"{side}_collar")
        add(f"{side}_shoulder_cap", f"{side}_collar",
            _capsule(h, ax, u, v, 0.0, length, [(0, 0.05 * s, 0.05 * s), (1, 0.064 * s, 0.064 * s)],
                     (0.04 * s, 0.062 * s)))  # fmt: skip
        limbs = (  # (piece, bone, profile (t, ru, rv) in units of s, cap lengths in units of s)
            ("upper_arm", "shoulder", [(0, .056, .056), (.35, .05, .052), (1, .041, .041)], (.05, .041)),
            ("forearm", "elbow", [(0, .04, .041), (.25, .037, .041), (1, .026, .032)], (.04, .029)),
            ("thigh", "hip", [(0, .088, .088), (.3, .08, .08), (1, .056, .056)], (.06, .056)),
            ("shin", "knee", [(0, .055, .055), (.3, .058, .055), (1, .036, .036)], (.055, .036)),
        )
        for piece, joint, prof, cap in limbs:
            bone = f"{side}_{joint}"
            h, _, length = seg(bone)
            u, v, ax = frame(bone)
            add(f"{side}_{piece}", bone, _capsule(h, ax, u, v, 0.0, length, [(t, a * s, b * s) for t, a, b in prof],
                                                  (cap[0] * s, cap[1] * s)))  # fmt: skip
        # hand: a flat paddle along the wrist bone, thin along its local Z (up in the T-pose: palm down)
        h, _, _ = seg(f"{side}_wrist")
        u, v, ax = frame(f"{side}_wrist")
        add(f"{side}_hand", f"{side}_wrist", _capsule(h, ax, u, v, 0.01 * s, 0.15 * s,
                                                      [(0, .02 * s, .042 * s), (.6, .018 * s, .048 * s),
                                                       (1, .014 * s, .04 * s)], (.03 * s, .035 * s)))  # fmt: skip
        # feet: the ankle bone reaches the ball of the foot; standing, it points down by ``tilt``
        ank, ball, length = seg(f"{side}_ankle")
        d = _unit3(ball - ank)
        n0 = _unit3(up - up.dot(d) * d)
        tilt = float(np.arcsin(np.clip(0.06 * s / length, 0.0, 0.6)))
        f = np.cos(tilt) * d + np.sin(tilt) * n0  # the foot's forward and up when standing
        n = -np.sin(tilt) * d + np.cos(tilt) * n0
        lat = np.cross(f, n)  # (n, lat, f): n x lat = f
        reach = length * np.cos(tilt)  # the ball's distance along f
        sole = -length * np.sin(tilt) - 0.015 * s  # the sole's height (along n) under the ankle
        add(f"{side}_foot", f"{side}_ankle",
            _capsule(ank, f, n, lat, -0.03 * s, reach, [(0, .034 * s, .036 * s), (.5, .03 * s, .046 * s),
                                                          (1, .026 * s, .048 * s)], (.03 * s, .02 * s),
                     lift=(sole + 0.034 * s, sole + 0.026 * s)))  # fmt: skip
        add(f"{side}_toes", f"{side}_foot",
            _capsule(ball, f, n, lat, 0.0, 0.04 * s, [(0, .022 * s, .046 * s), (1, .018 * s, .04 * s)],
                     (.015 * s, .025 * s), lift=(sole + length * np.sin(tilt) + 0.022 * s,
                                                 sole + length * np.sin(tilt) + 0.018 * s)))  # fmt: skip
    return pieces


def _rest_of(obj: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    bones = [obj.data.bones[n] for n in pm.JOINT_NAMES]
    return np.array([np.array(b.matrix_local) for b in bones]), np.array([b.tail_local for b in bones])


def proxy_pieces(obj: bpy.types.Object) -> list[_Piece]:
    """The pieces :func:`build_rig`'s proxy body is made of for ``obj``'s rest, in the mesh's vertex order."""
    return _proxy_pieces(*_rest_of(obj))


def _add_proxy_mesh(obj: bpy.types.Object, collection: bpy.types.Collection) -> bpy.types.Object:
    """A body mesh skinned to ``obj``: closed smooth pieces, each weighted to vertex groups named after bones."""
    pieces = proxy_pieces(obj)
    verts, faces, offset = [], [], 0
    for p in pieces:
        verts.append(p.verts)
        faces += [tuple(offset + i for i in f) for f in p.faces]
        offset += len(p.verts)
    mesh = bpy.data.meshes.new(f"{obj.name}_body")
    body = bpy.data.objects.new(f"{obj.name}_body", mesh)  # made before anything can fail: remove_rig finds it
    body[PROXY_TAG] = 1
    body.parent = obj  # the armature is at its rest placement, so the mesh's local space is armature space
    collection.objects.link(body)
    mesh.from_pydata(np.concatenate(verts).tolist(), [], faces)
    mesh.update()
    mesh.shade_smooth()
    _weight_proxy(body, pieces)
    mod = body.modifiers.new("Armature", "ARMATURE")
    mod.object = obj
    return body


def _weight_proxy(body: bpy.types.Object, pieces: list[_Piece]) -> None:
    """One vertex group per bone (SMPL order); each piece's vertices in its bones' groups at its weights."""
    groups = {n: body.vertex_groups.new(name=n) for n in pm.JOINT_NAMES}
    offset = 0
    for p in pieces:
        for k, bone in enumerate(p.bones):
            w = p.weights[:, k]
            for value in np.unique(w[w > 0]):
                ids = (offset + np.flatnonzero(w == value)).tolist()
                groups[bone].add(ids, float(value), "REPLACE")
        offset += len(p.verts)


def is_smpl_rig(obj: bpy.types.Object | None) -> bool:
    """True for an armature object whose bones include all 22 SMPL joint names."""
    if obj is None or obj.type != "ARMATURE":
        return False
    names = obj.data.bones.keys()
    return all(n in names for n in pm.JOINT_NAMES)


def rest_pose_of(obj: bpy.types.Object) -> pm.RestPose:
    """The rest of an SMPL-22 armature (armature space) for ``posemath.solve_pose``.

    Each bone's parent must be the SMPL parent's bone: the solver's formulas assume it.
    """
    if not is_smpl_rig(obj):
        raise ValueError(f"object {getattr(obj, 'name', obj)!r}: not an armature with the 22 SMPL bones")
    bones = obj.data.bones
    heads = np.zeros((pm.NUM_JOINTS, 3))
    rots = np.zeros((pm.NUM_JOINTS, 3, 3))
    for j, bone_name in enumerate(pm.JOINT_NAMES):
        b = bones[bone_name]
        want = pm.JOINT_NAMES[pm.PARENTS[j]] if pm.PARENTS[j] >= 0 else None
        have = b.parent.name if b.parent else None
        if have != want:
            raise ValueError(f"armature {obj.name!r}: bone {bone_name!r} has parent {have!r}, expected {want!r}")
        m = np.array(b.matrix_local)
        heads[j], rots[j] = m[:3, 3], m[:3, :3]
    return pm.RestPose(heads, rots)
