"""Batch mode: generate from a prompt (or key joints from a .npy) onto a new SMPL-22 rig, save a .blend, export.

    python -m blender_addon.batch --prompt "a person walks forward" --length 4 --samples 3 --out scene.blend
    python -m blender_addon.batch --joints motion.npy --out scene.blend --export clip.fbx
    blender --background --factory-startup --python-exit-code 1 --python blender_addon/batch.py -- \
        --prompt "a person jumps" --worker-python .venv/bin/python --out scene.blend --export clip.usdc

Generation (``--prompt``) uses the pipeline folder ``--model`` (default: the embedded default
model), in this process when ``torch`` and ``mdd_core`` import here (the project's venv with
the ``bpy`` module), else through the worker run by ``--worker-python``. Keying needs
``mdd_core.skeleton`` importable (the repository, or the add-on zip's ``vendor/``).

``--joints`` holds (T, 22, 3) or (S, T, 22, 3) positions (metres, Y up, 20 fps). With
several samples, each ``--export`` writes one file per sample, ``<stem>_<k><ext>``;
``--save-joints`` writes all samples' joints as one (S, T, 22, 3) ``.npy``. Exit status 0 on
success; 2 with one line on stderr for a bad input or a failed step.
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

__all__ = ["main", "run", "script_args", "request_of", "generate_joints"]

GENERATION_FLAGS = ("model", "length", "frames", "scale", "steps", "worker_python")  # besides --samples, --seed


def script_args(argv: Sequence[str] | None = None) -> list[str]:
    """The script's own arguments: after ``--`` under Blender, else ``sys.argv[1:]``."""
    argv = list(sys.argv if argv is None else argv)
    return argv[argv.index("--") + 1 :] if "--" in argv else argv[1:]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m blender_addon.batch", description=__doc__.split("\n\n")[0])
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--joints", type=Path, help=".npy of joints (T, 22, 3) or (S, T, 22, 3)")
    source.add_argument("--prompt", help="generate from this text with the model")
    p.add_argument("--model", type=Path, help="pipeline folder for --prompt (default: the embedded default model)")
    length = p.add_mutually_exclusive_group()
    length.add_argument("--seconds", "--length", dest="length", type=float,
                        help="length in seconds, rounded to whole tokens (0.2 s at 20 fps; default: 6)")
    length.add_argument("--frames", type=int, help="length in frames instead: >= 40, a multiple of 4")
    p.add_argument("--samples", type=int, default=1, help="motions to generate (default: %(default)s)")
    p.add_argument("--scale", type=float, help="guidance scale s (default: the model's)")
    p.add_argument("--steps", type=int, help="sampling steps (default: the model's)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where the model runs")
    p.add_argument("--worker-python", default="",
                   help="run the model in a worker with this Python (default: in this process when it can)")
    p.add_argument("--save-joints", type=Path, help="write the joints (S, T, 22, 3) to this .npy")
    p.add_argument("--out", type=Path, help="write the scene to this .blend")
    p.add_argument("--export", action="append", default=[], type=Path,
                   help="export to .bvh, .fbx, .usd/.usda/.usdc (repeatable)")  # fmt: skip
    p.add_argument("--name", help="action name; default: the prompt, or the joints file's stem")
    p.add_argument("--in-place", action="store_true", help="remove the horizontal root motion")
    p.add_argument("--template-rig", action="store_true",
                   help="use the skeleton template's rig instead of one fitted to the motion")  # fmt: skip
    p.add_argument("--usd-y-up", action="store_true", help="write USD files with Y up")
    exact = ("location keys on every bone whose length varies in the clip (default: rotations on the rig's "
             "fixed skeleton, root location only, as FBX importers and game engines read)")  # fmt: skip
    p.add_argument("--exact-joints", action="store_true", help=exact)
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


def request_of(args: argparse.Namespace):  # noqa: ANN201 - a mdd_core.request.GenerationRequest
    """The command line as a checked generation request (the project's one request type); errors name the flag."""
    from mdd_core.request import GenerationRequest

    try:
        return GenerationRequest.from_prompt(args.prompt or "", seconds=args.length, frames=args.frames,
                                             samples=args.samples, scale=args.scale, steps=args.steps,
                                             seed=args.seed).check()  # fmt: skip
    except ValueError as err:
        text = str(err)
        flag = {"seconds": "--seconds", "frames": "--frames", "prompt": "--prompt"}.get(text.split(" ", 1)[0])
        raise ValueError(f"{flag}{text[text.index(' '):]}" if flag else f"--{text}") from None


def _progress(step: int, total: int) -> None:
    if step == total or step % max(1, total // 10) == 0:
        print(f"generate: step {step}/{total}", file=sys.stderr, flush=True)


def generate_joints(args: argparse.Namespace) -> np.ndarray:
    """The motions for ``--prompt``: (S, T, 22, 3)."""
    from .generate import find_generate_fn

    fn = find_generate_fn(str(args.model) if args.model else "", args.device, worker_python=args.worker_python,
                          in_process=False if args.worker_python else None)  # fmt: skip
    return fn(request_of(args), _progress)


def _save_npy(path: Path, array: np.ndarray) -> None:
    tmp = path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:8]}.npy")
    try:
        np.save(tmp, array)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def run(args: argparse.Namespace, report: object = None) -> list[Path]:
    """Generate or load the motion, build the rig, key it, write the requested files; returns the files written."""
    report = report or (lambda level, msg: print(msg))
    if not args.out and not args.export and not args.save_joints:
        raise ValueError("nothing to write: give --out, --export and/or --save-joints")
    for path in args.export:
        export.format_of(path)
    for flag, path, ext in (("--out", args.out, ".blend"), ("--save-joints", args.save_joints, ".npy")):
        if path is not None and (path.suffix.lower() != ext or not path.parent.is_dir()):
            raise ValueError(f"{flag} {path}: expected a {ext} file in an existing folder")
    if args.joints is not None:
        given = [f"--{k.replace('_', '-')}" for k in GENERATION_FLAGS if getattr(args, k) not in (None, "")]
        if given or args.samples != 1:
            raise ValueError(f"{', '.join(given or ['--samples'])}: only for --prompt, not with --joints")
    else:
        request_of(args)
    if args.prompt is not None:
        joints = posemath.check_joints(generate_joints(args), name="generated joints")
        name = args.name or args.prompt
    else:
        try:
            joints = posemath.check_joints(np.load(args.joints, allow_pickle=False), name=str(args.joints))
        except (OSError, ValueError) as err:
            raise ValueError(f"--joints {args.joints}: {err}") from err
        name = args.name or args.joints.stem
    written = []
    if args.save_joints:
        _save_npy(args.save_joints, joints.astype(np.float32))
        written.append(args.save_joints)
    if not args.out and not args.export:
        return written
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    rest = None if args.template_rig else posemath.fit_rest_joints(joints)
    obj = build_rig(scene, rest, name="SMPL22")
    keyed = key_motion(obj, joints, name=name, scene=scene, in_place=args.in_place, exact_joints=args.exact_joints,
                       report=report)  # fmt: skip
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
