"""The SMPL-22 rig's proxy body (``rig.build_rig(..., proxy_mesh=True)``): its proportions, and a picture.

    PYTHONPATH=. .venv/bin/python benchmarks/proxy_body.py [--out assets/previews/proxy_body.png]

Prints the body's measures on the template rig (stature, head height, widths of the torso and the
limbs across their bones' middles, as ``tests/blender/test_proxy_body.py`` measures them) and writes
a Workbench picture of three panels: the template rig at its rest (T-pose), and a rig fitted to a
fixture motion (``tests/fixtures/humanml3d_repr``: real HumanML3D joints ``upstream_012314``, and
the ``01_walk_turn`` walk) keyed with ``keying.key_motion`` and shown at one frame each. Needs libEGL
(BLENDER.md §1); the measures do not.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "blender"))

import bpy  # noqa: E402
from addon_helpers import fixture_motion  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402
from blender_addon.render import check_egl  # noqa: E402

PANEL = (256, 384)  # width, height of one panel
POSES = (("upstream_012314", 0.55), ("01_walk_turn", 0.3))  # motion, where in it (fraction of its frames)
SKIN = (0.86, 0.62, 0.45, 1.0)


def evaluated_vertices(obj: bpy.types.Object) -> np.ndarray:
    """World vertices (n, 3) of a mesh object as the depsgraph evaluates it (the Armature modifier applied)."""
    ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    mesh = ev.to_mesh()
    co = np.zeros(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    ev.to_mesh_clear()
    mw = np.array(ev.matrix_world)
    return co.reshape(-1, 3) @ mw[:3, :3].T + mw[:3, 3]


def section_width(verts: np.ndarray, edges: np.ndarray, a: np.ndarray, b: np.ndarray, across: np.ndarray,
                  reach: float) -> float:  # fmt: skip
    """The body's width along ``across`` where the plane through the middle of a->b (perpendicular to it)
    cuts the mesh's edges, counting the cuts within ``reach`` of that middle."""
    mid, d = 0.5 * (a + b), (b - a) / np.linalg.norm(b - a)
    h = (verts - mid) @ d
    ha, hb = h[edges[:, 0]], h[edges[:, 1]]
    cut = (ha * hb < 0) & (ha != hb)
    w = (ha[cut] / (ha[cut] - hb[cut]))[:, None]
    pts = verts[edges[cut, 0]] * (1 - w) + verts[edges[cut, 1]] * w
    x = (pts - mid)[np.linalg.norm(pts - mid, axis=1) < reach] @ across
    return float(x.max() - x.min())


def mesh_edges(body: bpy.types.Object) -> np.ndarray:
    """(m, 2) vertex indices of the mesh's edges."""
    edges = np.zeros(len(body.data.edges) * 2, dtype=np.int64)
    body.data.edges.foreach_get("vertices", edges)
    return edges.reshape(-1, 2)


def measures(obj: bpy.types.Object) -> dict[str, float]:
    """Stature, head height (the topmost shell's extent) and widths across the middles of segments (m)."""
    (body,) = rig.proxy_meshes(obj)
    verts = evaluated_vertices(body)
    j = {n: np.array(obj.data.bones[n].head_local) for n in pm.JOINT_NAMES}
    x, z = np.array([1.0, 0, 0]), np.array([0, 0, 1.0])
    head = verts[rig_shell_of(body, int(np.argmax(verts[:, 2])))]
    e = mesh_edges(body)
    return {
        "stature": float(verts[:, 2].max() - verts[:, 2].min()),
        "head_height": float(head[:, 2].max() - head[:, 2].min()),
        "head_bottom_over_neck_joint": float(head[:, 2].min() - j["neck"][2]),
        "chest_width": section_width(verts, e, j["spine2"], j["spine3"], x, 0.3),
        "waist_width": section_width(verts, e, j["spine1"], j["spine2"], x, 0.3),
        "hip_width": section_width(verts, e, j["pelvis"] - [0, 0, 0.01], j["pelvis"] + [0, 0, 0.01], x, 0.3),
        "thigh_width": section_width(verts, e, j["L_hip"], j["L_knee"], x, 0.12),
        "shin_width": section_width(verts, e, j["L_knee"], j["L_ankle"], x, 0.1),
        "upper_arm_width": section_width(verts, e, j["L_shoulder"], j["L_elbow"], z, 0.1),
        "forearm_width": section_width(verts, e, j["L_elbow"], j["L_wrist"], z, 0.1),
    }


def rig_shell_of(body: bpy.types.Object, vertex: int) -> np.ndarray:
    """The indices of the connected piece (shell) of ``body``'s mesh holding ``vertex``."""
    parent = np.arange(len(body.data.vertices))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, b in mesh_edges(body):
        parent[find(a)] = find(b)
    roots = np.array([find(i) for i in range(len(parent))])
    return np.flatnonzero(roots == roots[vertex])


def _look_at(cam: bpy.types.Object, target: np.ndarray, direction: np.ndarray, distance: float) -> None:
    from mathutils import Vector

    d = Vector(direction.tolist()).normalized()
    cam.location = Vector(target.tolist()) + d * distance
    cam.rotation_euler = (-d).to_track_quat("-Z", "Y").to_euler()


def render(out: Path) -> Path:
    """The picture: the template rig's rest, then each of ``POSES`` on a rig fitted to its motion."""
    from PIL import Image, ImageDraw

    check_egl()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.render.resolution_x, sc.render.resolution_y = PANEL
    sc.render.resolution_percentage = 100
    sc.render.image_settings.file_format = "PNG"
    sc.render.image_settings.color_mode = "RGB"
    sc.view_settings.view_transform = "Standard"
    sh = sc.display.shading
    sh.light, sh.color_type, sh.show_shadows, sh.show_cavity = "STUDIO", "OBJECT", True, True
    sh.background_type, sh.background_color = "VIEWPORT", (0.95, 0.95, 0.95)
    sc.display.light_direction = (0.4, 0.3, 0.85)
    sc.world = bpy.data.worlds.new("bg")
    sc.world.color = (0.93, 0.93, 0.93)
    rigs = [("rest (T-pose)", rig.build_rig(sc, name="rest", proxy_mesh=True), 1)]
    for motion, where in POSES:
        joints = fixture_motion(motion)
        obj = rig.build_rig(sc, pm.fit_rest_joints(joints), name=motion, proxy_mesh=True)
        keying.key_motion(obj, joints, name=motion, scene=sc)
        rigs.append((f"{motion}, frame {round(where * len(joints))}", obj, max(1, round(where * len(joints)))))
    for _, obj, _ in rigs:
        rig.proxy_meshes(obj)[0].color = SKIN
    cam_data = bpy.data.cameras.new("cam")
    cam_data.type, cam_data.ortho_scale, cam_data.clip_end = "ORTHO", 2.3, 200.0
    cam = bpy.data.objects.new("cam", cam_data)
    sc.collection.objects.link(cam)
    sc.camera = cam
    me = bpy.data.meshes.new("floor")
    floor = bpy.data.objects.new("floor", me)
    floor.color = (0.75, 0.77, 0.8, 1.0)
    sc.collection.objects.link(floor)
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, obj, frame) in enumerate(rigs):
            for _, other, _ in rigs:
                for o in (other, *rig.proxy_meshes(other)):
                    o.hide_render = other is not obj
            sc.frame_set(frame)
            verts = evaluated_vertices(rig.proxy_meshes(obj)[0])
            lo, hi = verts.min(axis=0), verts.max(axis=0)
            me.clear_geometry()
            me.from_pydata([(-50, -50, lo[2]), (50, -50, lo[2]), (50, 50, lo[2]), (-50, 50, lo[2])], [], [(0, 1, 2, 3)])
            centre = 0.5 * (lo + hi)
            ev = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
            mw = np.array(ev.matrix_world)[:3, :3]
            left = mw @ np.array(ev.pose.bones["L_hip"].head - ev.pose.bones["R_hip"].head)
            fwd = np.cross(left, [0.0, 0.0, 1.0])
            fwd /= np.linalg.norm(fwd)
            side = np.cross([0.0, 0.0, 1.0], fwd)  # the figure's right
            view = fwd * math.cos(math.radians(35)) + side * math.sin(math.radians(35)) + [0, 0, 0.22]
            _look_at(cam, np.array([centre[0], centre[1], lo[2] + 0.48 * (hi[2] - lo[2]) + 0.05]), view, 10.0)
            sc.render.filepath = str(Path(tmp) / f"{i}.png")
            bpy.ops.render.render(write_still=True)
            panels.append((label, Image.open(sc.render.filepath).convert("RGB")))
    sheet = Image.new("RGB", (PANEL[0] * len(panels), PANEL[1]), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (label, p) in enumerate(panels):
        sheet.paste(p, (i * PANEL[0], 0))
        draw.text((i * PANEL[0] + 6, 5), label, fill=(40, 40, 40))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "assets" / "previews" / "proxy_body.png")
    parser.add_argument("--no-render", action="store_true", help="print the measures only")
    args = parser.parse_args(argv)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    for label, rest in (("template", None), ("template x 0.6", 0.6 * rig.template_rest_joints())):
        m = measures(rig.build_rig(bpy.context.scene, rest, proxy_mesh=True))
        print(f"{label}: " + ", ".join(f"{k} {v * 100:.1f} cm" for k, v in m.items())
              + f", head/stature {m['head_height'] / m['stature'] * 100:.1f} %")
    if not args.no_render:
        png = render(args.out)
        print(f"wrote {png} ({png.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
