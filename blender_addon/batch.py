"""Batch mode: key joints from a .npy onto a new SMPL-22 rig, save a .blend and/or export.

    python -m blender_addon.batch --joints motion.npy --out scene.blend --export clip.fbx
    blender --background --factory-startup --python-exit-code 1 --python blender_addon/batch.py -- \
        --joints motion.npy --out scene.blend
    blender --background --python-exit-code 1 --python-expr "import sys; sys.path.insert(0, '<repo>'); \
        from blender_addon.batch import main; sys.exit(main())" -- --joints motion.npy --out scene.blend

(The Blender binary needs ``mdd_core`` and its imports, numpy and scipy, importable.)

``--joints`` holds (T, 22, 3) or (S, T, 22, 3) positions (metres, Y up, 20 fps). With
several samples, each ``--export`` writes one file per sample, ``<stem>_<k><ext>``. Exit
status 0 on success; 2 with one line on stderr for a bad input or a failed step.
"""

from __future__ import annotations

import argparse
import os
import sys
import uuid
from collections.abc import Sequence
from pathlib import Path

if __package__ in (None, ""):  # run as a script by ``blender --python``: import the package instead
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from blender_addon.batch import main

    sys.exit(main())

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from . import export, posemath  # noqa: E402
from .keying import key_motion  # noqa: E402
from .rig import build_rig  # noqa: E402

__all__ = ["main", "run", "script_args"]


def script_args(argv: Sequence[str] | None = None) -> list[str]:
    """The script's own arguments: after ``--`` under Blender, else ``sys.argv[1:]``."""
    argv = list(sys.argv if argv is None else argv)
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m blender_addon.batch", description=__doc__.split("\n\n")[0])
    p.add_argument("--joints", required=True, type=Path, help=".npy of joints (T, 22, 3) or (S, T, 22, 3)")
    p.add_argument("--out", type=Path, help="write the scene to this .blend")
    p.add_argument("--export", action="append", default=[], type=Path,
                   help="export to .bvh, .fbx, .usd/.usda/.usdc (repeatable)")  # fmt: skip
    p.add_argument("--name", help="action name (the prompt); default: the file's stem")
    p.add_argument("--in-place", action="store_true", help="remove the horizontal root motion")
    p.add_argument("--template-rig", action="store_true",
                   help="use the skeleton template's rig instead of one fitted to the motion")  # fmt: skip
    p.add_argument("--usd-y-up", action="store_true", help="write USD files with Y up")
    return p


def _save_blend(path: Path) -> None:
    if path.suffix.lower() != ".blend":
        raise ValueError(f"--out {path}: expected a .blend file")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"--out {path}: folder {path.parent} does not exist")
    tmp = path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:8]}.blend")
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(tmp), copy=True, compress=False)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def run(args: argparse.Namespace, report: object = None) -> list[Path]:
    """Build the rig, key the motion, write the requested files; returns the files written."""
    report = report or (lambda level, msg: print(msg))
    if not args.out and not args.export:
        raise ValueError("nothing to write: give --out and/or --export")
    for path in args.export:
        export.format_of(path)
    try:
        joints = posemath.check_joints(np.load(args.joints, allow_pickle=False), name=str(args.joints))
    except (OSError, ValueError) as err:
        raise ValueError(f"--joints {args.joints}: {err}") from err
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rest = None if args.template_rig else posemath.fit_rest_joints(joints)
    obj = build_rig(scene, rest, name="SMPL22")
    keyed = key_motion(obj, joints, name=args.name or args.joints.stem, scene=scene, in_place=args.in_place,
                       report=report)  # fmt: skip
    written = []
    for path in args.export:
        if len(keyed.actions) == 1:
            written.append(export.export_motion(obj, path, scene=scene, y_up=args.usd_y_up, report=report))
            continue
        for k, act in enumerate(keyed.actions):
            out = path.with_name(f"{path.stem}_{k}{path.suffix}")
            written.append(export.export_motion(obj, out, scene=scene, sample=act, y_up=args.usd_y_up, report=report))
    if args.out:
        _save_blend(args.out)
        written.append(args.out)
        report({"INFO"}, f"Saved {args.out}")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    """Run with ``argv`` (the script's own arguments; default: from ``sys.argv``); returns the exit status."""
    args = _parser().parse_args(script_args() if argv is None else list(argv))
    try:
        run(args)
    except (ValueError, OSError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
