"""Retargeting onto characters made by other people: figures per character and the README's pictures.

    MDD_CHARACTERS=<folder> .venv/bin/python benchmarks/real_characters.py [--render] [--json out.json]

The characters of ``tests/blender/real_characters.py`` (sources, licences and SHA-256 in
``tests/data/characters/LICENSE.md``; the files are looked for in ``$MDD_CHARACTERS``, else in
``tests/data/characters``), each imported with Blender's importer at its defaults, mapped as batch
``--target`` maps it (``retarget.guess_mapping``, or a VRM's own humanoid table) and keyed with
``retarget.retarget_motion`` (foot lock off) from:

* ``upstream_012314``: real HumanML3D joints (``tests/fixtures/humanml3d_repr``, 170 frames);
* ``01_walk_turn``: the fixtures' walk (template bone lengths, 160 frames).

A character whose rig lacks a bone for some SMPL joint is keyed with those joints virtual; all are measured with
``real_characters.measure_sparse``, which also gives the angle of the segments that jump a virtual joint (the
bend the rig cannot make). A rig that cannot be keyed (``Character.refused``) gets its one-line refusal.

Measured on Blender's evaluated pose (``frame_set`` per frame; ``tests/blender/imported_rigs.measure``):
per-joint world position error of the mapped bones' heads against the source joints placed as the
add-on places them (object transform, leg-length scale), divided by that scale, in mm (mean, max);
the angle between each driven segment and the source's (max, degrees); the pelvis-spine segment's
(upright); the lowest foot joint over the clip against the rest's (mm; feet on the floor).

Then rigs built from the motion's own rest with some bones left out (``real_characters.rig_without``),
through ``retarget.retarget_motion`` (no file needed).

``--render`` writes ``assets/previews/characters_<key>.png`` for the characters whose licence allows showing
them (``Character.picture``), and ``characters_gallery.png`` (the middle pose of each): five poses of
``upstream_012314``
side by side, Workbench engine, orthographic camera following the pelvis at a three-quarter view.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "blender"))

import bpy  # noqa: E402
import imported_rigs as ir  # noqa: E402
import real_characters as rc  # noqa: E402
from addon_helpers import fixture_motion  # noqa: E402
from workbench import look_at, ortho_camera, studio_scene  # noqa: E402

from blender_addon import placement, retarget, sparse_rig  # noqa: E402
from blender_addon import posemath as pm  # noqa: E402

MOTIONS = ("upstream_012314", "01_walk_turn")
RENDER_MOTION = "upstream_012314"
PANEL = (300, 400)  # width, height of one pose
POSES = 5
SYNTHETIC = (("spine2",), ("spine2", "L_collar", "R_collar"), ("spine2", "spine3"),
             ("spine2", "spine3", "L_collar", "R_collar"), ("L_foot", "R_foot"))  # fmt: skip


def measure(c: rc.Character, motion: str) -> dict:
    """Import ``c`` into an empty scene, map it as batch ``--target`` does (``real_characters.character_mapping``),
    retarget ``motion`` (joints it has no bone for are virtual), measure; the armature stays in the scene."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = rc.path_of(c)
    obj = rc.import_character(path)
    mapping = rc.character_mapping(c, obj, path)
    preset = c.preset if c.preset == "VRM table" else retarget.guess_mapping(obj)[0]
    full, virtual = sparse_rig.sparse_mapping(obj, mapping)
    joints = fixture_motion(motion)
    t0 = time.perf_counter()
    keyed = retarget.retarget_motion(obj, joints, name=motion, mapping=mapping, foot_lock=False)
    keying_s = time.perf_counter() - t0
    scale = float(keyed.actions[0]["mdd_root_scale"])
    m = rc.measure_sparse(obj, full, virtual, joints, scale)
    rest = sparse_rig.sparse_rest_pose(obj, full, virtual)
    return {"character": c.key, "preset": preset + (f" + virtual {', '.join(virtual)}" if virtual else ""),
            "motion": motion, "frames": len(joints), "leg_scale": scale, "retarget_s": keying_s, **m, "_obj": obj,
            "_pelvis": full["pelvis"],
            "_rest_world": placement.to_world(np.array(obj.matrix_world), rest.heads)}  # fmt: skip


def refusal(c: rc.Character) -> str:
    """The one line a rig that cannot be keyed is refused with."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    path = rc.path_of(c)
    obj = rc.import_character(path)
    try:
        retarget.check_target(obj, rc.character_mapping(c, obj, path))
    except ValueError as err:
        return str(err)
    return "(not refused)"


def render(row: dict, out: Path) -> Path:
    """Five poses of the keyed motion on the character, side by side, one PNG."""
    from PIL import Image, ImageDraw

    obj = row["_obj"]
    sc = bpy.context.scene
    studio_scene(sc, PANEL)
    sc.display.shading.show_cavity = False  # as the pictures were first made
    for o in bpy.data.objects:  # the character's skin only: props the file carries beside it are not shown
        if o.type == "MESH":
            o.color = (0.86, 0.62, 0.45, 1.0)
            o.hide_render = not any(m.type == "ARMATURE" and m.object == obj for m in o.modifiers)
    rest = row["_rest_world"]
    left = rest[pm.L_HIP] - rest[pm.R_HIP]
    forward = np.cross(left, [0.0, 0.0, 1.0])
    forward /= np.linalg.norm(forward)
    side = np.cross([0.0, 0.0, 1.0], forward)
    floor_z = float(rest[[pm.L_FOOT, pm.R_FOOT, pm.L_ANKLE, pm.R_ANKLE], 2].min()) - 0.03
    height = float(rest[pm.HEAD, 2] - floor_z) + 0.25
    me = bpy.data.meshes.new("floor")
    me.from_pydata([(-50, -50, floor_z), (50, -50, floor_z), (50, 50, floor_z), (-50, 50, floor_z)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("floor", me)
    floor.color = (0.75, 0.77, 0.8, 1.0)
    sc.collection.objects.link(floor)
    cam = ortho_camera(sc, height * 1.3)
    frames = np.linspace(1, row["frames"], POSES + 2)[1:-1].round().astype(int)
    view = forward * math.cos(math.radians(35)) + side * math.sin(math.radians(35)) + np.array([0, 0, 0.25])
    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, f in enumerate(frames):
            sc.frame_set(int(f))
            pelvis = ir.evaluated_heads(obj, [row["_pelvis"]], [int(f)])[0, 0]
            target = np.array([pelvis[0], pelvis[1], floor_z + height * 0.45])
            look_at(cam, target, view, 10.0)
            sc.render.filepath = str(Path(tmp) / f"{i}.png")
            bpy.ops.render.render(write_still=True)
            panels.append(Image.open(sc.render.filepath).convert("RGB"))
    sheet = Image.new("RGB", (PANEL[0] * len(panels), PANEL[1] + 22), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, (p, f) in enumerate(zip(panels, frames, strict=True)):
        sheet.paste(p, (i * PANEL[0], 22))
        draw.text((i * PANEL[0] + 6, 5), f"frame {f}", fill=(40, 40, 40))
    draw.text((6 + PANEL[0] * (len(panels) - 1) + 70, 5), row["character"], fill=(40, 40, 40))
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out, optimize=True)
    return out


def gallery(keys: list[str], folder: Path, out: Path, *, pose: int = 2, columns: int = 5, scale: float = 0.6) -> Path:
    """One picture of all characters: pose ``pose`` of each ``characters_<key>.png`` strip, labelled, in a grid."""
    from PIL import Image, ImageDraw

    w, h = int(PANEL[0] * scale), int(PANEL[1] * scale)
    rows = -(-len(keys) // columns)
    sheet = Image.new("RGB", (w * min(columns, len(keys)), (h + 18) * rows), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for i, key in enumerate(keys):
        strip = Image.open(folder / f"characters_{key}.png").convert("RGB")
        tile = strip.crop((pose * PANEL[0], 22, (pose + 1) * PANEL[0], 22 + PANEL[1])).resize((w, h), Image.LANCZOS)
        x, y = (i % columns) * w, (i // columns) * (h + 18)
        sheet.paste(tile, (x, y + 18))
        draw.text((x + 6, y + 3), key, fill=(40, 40, 40))
    sheet.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--render", action="store_true", help="write assets/previews/characters_<key>.png")
    parser.add_argument("--out", type=Path, default=ROOT / "assets" / "previews")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    rows = []
    print(f"characters from {rc.folder()}")
    print("| character | preset | motion | frames | leg scale | pos mean mm | pos max mm | segment max ° "
          "| across a virtual joint max ° | pelvis-spine max ° | lowest foot vs rest mm | retarget s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for c in rc.CHARACTERS:
        path = rc.path_of(c)
        if path is None:
            print(f"| {c.key} | (file missing: {c.file}) |")
            continue
        if rc.sha256(path) != c.sha256:
            raise SystemExit(f"{path}: SHA-256 differs from tests/data/characters/LICENSE.md")
        if c.refused:
            print(f"| {c.key} | refused: {refusal(c)} |")
            continue
        for motion in MOTIONS:
            row = measure(c, motion)
            skipped = f"{row['skipped_max_deg']:.2f}" if row["preset"].count("virtual") else "-"
            print(f"| {c.key} | {row['preset']} | {motion} | {row['frames']} | {row['leg_scale']:.3f} "
                  f"| {row['pos_mean_mm']:.1f} | {row['pos_max_mm']:.1f} | {row['dir_max_deg']:.4f} | {skipped} "
                  f"| {row['spine_dir_deg']:.4f} | {row['lowest_foot_vs_rest_mm']:+.3f} | {row['retarget_s']:.2f} |")
            if args.render and c.picture and motion == RENDER_MOTION:
                png = render(row, args.out / f"characters_{c.key}.png")
                print(f"wrote {png} ({png.stat().st_size // 1024} KB)", file=sys.stderr)
            rows.append({k: v for k, v in row.items() if not k.startswith("_")})
    if args.render:
        shown = [c.key for c in rc.CHARACTERS if c.picture and (args.out / f"characters_{c.key}.png").is_file()]
        png = gallery(shown, args.out, args.out / "characters_gallery.png")
        print(f"wrote {png} ({png.stat().st_size // 1024} KB)", file=sys.stderr)
    print("\nrigs built from the motion's rest without some bones (virtual joints, upstream_012314):")
    print("| bones left out | pos mean mm | pos max mm | segment max ° | across a virtual joint max ° "
          "| lowest foot vs rest mm |")
    print("|---|---|---|---|---|---|")
    for drop in SYNTHETIC:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        obj = rc.rig_without(drop)
        _, mapping = retarget.guess_mapping(obj)
        full, virtual = sparse_rig.sparse_mapping(obj, mapping)
        joints = fixture_motion(RENDER_MOTION)
        keyed = retarget.retarget_motion(obj, joints, name="clip", foot_lock=False)
        m = rc.measure_sparse(obj, full, virtual, joints, keyed.actions[0]["mdd_root_scale"])
        print(f"| {', '.join(drop)} | {m['pos_mean_mm']:.1f} | {m['pos_max_mm']:.1f} | {m['dir_max_deg']:.4f} "
              f"| {m['skipped_max_deg']:.2f} | {m['lowest_foot_vs_rest_mm']:+.3f} |")
        rows.append({"synthetic": list(drop), **m})
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
