"""The SMPL-22 rig's proxy body (``rig.build_rig(..., proxy_mesh=True)``): its proportions, and a picture.

    PYTHONPATH=. .venv/bin/python benchmarks/proxy_body.py [--out assets/previews/proxy_body.png]

Prints the body's measures (stature, head height, widths of the torso and the limbs across their bones'
middles: ``tests/blender/body_measures.py``, as the tests measure them) on the template rig, on one scaled
by 0.6 and on one fitted to real joints, and writes a Workbench picture of three panels: the template rig
at its rest (T-pose), then rigs fitted to fixture motions (``tests/fixtures/humanml3d_repr``: real HumanML3D
joints ``upstream_012314``, and the ``01_walk_turn`` walk) keyed with ``keying.key_motion``, one frame each.
``--no-render`` prints the measures only; the picture needs libEGL (BLENDER.md §1).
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
from body_measures import evaluated_vertices, measures  # noqa: E402
from workbench import look_at, ortho_camera, studio_scene  # noqa: E402

from blender_addon import keying, rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402

PANEL = (224, 360)  # width, height of one panel
POSES = (("upstream_012314", 0.55), ("01_walk_turn", 0.3))  # motion, where in it (fraction of its frames)
SKIN = (0.86, 0.62, 0.45, 1.0)


def render(out: Path) -> Path:
    """The picture: the template rig's rest, then each of ``POSES`` on a rig fitted to its motion."""
    from PIL import Image, ImageDraw

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    studio_scene(sc, PANEL)
    rigs = [("rest (T-pose)", rig.build_rig(sc, name="rest", proxy_mesh=True), 1)]
    for motion, where in POSES:
        joints = fixture_motion(motion)
        obj = rig.build_rig(sc, pm.fit_rest_joints(joints), name=motion, proxy_mesh=True)
        keying.key_motion(obj, joints, name=motion, scene=sc)
        rigs.append((f"{motion}, frame {round(where * len(joints))}", obj, max(1, round(where * len(joints)))))
    for _, obj, _ in rigs:
        rig.proxy_meshes(obj)[0].color = SKIN
    cam = ortho_camera(sc, 2.3)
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
            look_at(cam, np.array([centre[0], centre[1], lo[2] + 0.48 * (hi[2] - lo[2]) + 0.05]), view, 10.0)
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
    rests = (("template", None), ("template x 0.6", 0.6 * rig.template_rest_joints()),
             ("fitted to upstream_012314", pm.fit_rest_joints(fixture_motion("upstream_012314"))))
    for label, rest in rests:
        obj = rig.build_rig(bpy.context.scene, rest, proxy_mesh=True)
        m = measures(obj, rig.proxy_meshes(obj)[0])
        print(f"{label}: " + ", ".join(f"{k} {v * 100:.1f} cm" for k, v in m.items())
              + f", head/stature {m['head_height'] / m['stature'] * 100:.1f} %")
    if not args.no_render:
        png = render(args.out)
        print(f"wrote {png} ({png.stat().st_size // 1024} KB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
