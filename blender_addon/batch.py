"""Batch mode: generate from a prompt (or key joints from a .npy) onto a new SMPL-22 rig, save a .blend, export.

    python -m blender_addon.batch --prompt "a person walks forward" --length 4 --samples 3 --out scene.blend
    python -m blender_addon.batch --joints motion.npy --out scene.blend --export clip.fbx
    python -m blender_addon.batch --joints motion.npy --proxy-mesh --export clip.fbx   # with a skinned body
    python -m blender_addon.batch --prompt "a person waves" --target character.fbx --out scene.blend --export out.fbx
    blender --background --factory-startup --python-exit-code 1 --python blender_addon/batch.py -- \
        --prompt "a person jumps" --worker-python .venv/bin/python --out scene.blend --export clip.usdc

Generation (``--prompt``) uses the pipeline folder ``--model`` (default: the embedded default
model), in this process when ``torch`` and ``mdd_core`` import here (the project's venv with
the ``bpy`` module), else through the worker run by ``--worker-python``. Keying needs
``mdd_core.skeleton`` importable (the repository, or the add-on zip's ``vendor/``).

``--joints`` holds (T, 22, 3) or (S, T, 22, 3) positions (metres, Y up, 20 fps). With
several samples, each ``--export`` writes one file per sample, ``<stem>_<k><ext>``;
``--save-joints`` writes all samples' joints as one (S, T, 22, 3) ``.npy``. Exit status 0 on
success; 2 with one line on stderr for a bad input or a failed step, and then no file is
written (each goes to a temporary name first and all are renamed at the end).

``--target`` keys the user's character instead of a new SMPL-22 rig: a .fbx, .glb/.gltf or .vrm read
by Blender's importer at its defaults (a VRM's own humanoid table says which bone is which), or a .blend
whose objects are appended. Its armature
(the only one, or ``--armature NAME``) is retargeted as the panel does (``retarget.motion_keyer``:
the best bone-name preset or the names and hierarchy, with ``--mapping FILE``'s bones over them, foot lock
unless ``--no-foot-lock``); the file's armature is checked
before any generation. ``--replace`` removes the samples this add-on keyed on it earlier (a .blend
from an earlier run), once the new ones are keyed.
"""

from __future__ import annotations

import argparse
import contextlib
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
from .bone_names import read_mapping_file, vrm_mapping  # noqa: E402
from .keying import replace_samples  # noqa: E402
from .retarget import check_target, guess_mapping, motion_keyer  # noqa: E402
from .rig import build_rig, is_smpl_rig  # noqa: E402

__all__ = ["main", "run", "script_args", "request_of", "generate_joints", "import_character", "pick_armature",
           "target_mapping", "CHARACTER_FORMATS"]  # fmt: skip

CHARACTER_FORMATS = {".fbx": "FBX", ".glb": "glTF", ".gltf": "glTF", ".vrm": "glTF", ".blend": "blend"}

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
    p.add_argument("--proxy-mesh", action="store_true",
                   help="give the new SMPL-22 rig a skinned mannequin body; FBX and USD exports carry it")  # fmt: skip
    p.add_argument("--target", type=Path,
                   help="key this character (.fbx .glb .gltf .vrm .blend) instead of a new SMPL-22 rig")  # fmt: skip
    p.add_argument("--armature", help="the --target file's armature object to key (needed when it has several)")
    p.add_argument("--mapping", type=Path,
                   help="--target: bone map file (the panel's Save Bone Map JSON, or lines 'SMPL_joint bone'); "
                        "joints it leaves out are found as the panel's Auto finds them")  # fmt: skip
    p.add_argument("--no-foot-lock", action="store_true", help="--target: do not pin the feet in contact")
    p.add_argument("--replace", action="store_true",
                   help="--target: remove the samples this add-on keyed on it before (default: add beside them)")
    p.add_argument("--usd-y-up", action="store_true", help="write USD files with Y up")
    exact = ("location keys on every bone whose length varies in the clip (default: rotations on the rig's "
             "fixed skeleton, root location only, as FBX importers and game engines read)")  # fmt: skip
    p.add_argument("--exact-joints", action="store_true", help=exact)
    return p


def _save_blend(path: Path) -> None:
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True, compress=False)


def _one_line(err: BaseException) -> str:
    """An importer's error in one line: its report, or the last line of the traceback Blender wraps it in."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip() and not line.startswith("Location: ")]
    if not lines:
        return type(err).__name__
    return (lines[-1] if "Traceback" in lines[0] else lines[0]).removeprefix("Error: ")


def import_character(path: Path) -> list[bpy.types.Object]:
    """The objects ``path`` adds to the scene: Blender's FBX or glTF importer at its defaults, or a .blend's objects
    appended; ValueError/OSError in one line naming ``--target`` for a missing, unreadable or foreign file."""
    kind = CHARACTER_FORMATS.get(path.suffix.lower())
    if kind is None:
        raise ValueError(f"--target {path}: expected a {', '.join(CHARACTER_FORMATS)} file")
    if not path.is_file():
        raise FileNotFoundError(f"--target {path}: no such file")
    try:
        with path.open("rb") as f:
            f.read(1)
    except OSError as err:
        raise OSError(f"--target {path}: cannot read it ({err.strerror})") from None
    scene = bpy.context.scene
    before = set(bpy.data.objects.keys())
    try:
        if kind == "blend":
            with bpy.data.libraries.load(str(path), link=False) as (source, dest):
                dest.objects = list(source.objects)
            for obj in dest.objects:  # appended objects are in no scene until linked
                if obj is not None and obj.name not in scene.collection.objects:
                    scene.collection.objects.link(obj)
        else:
            op = bpy.ops.import_scene.fbx if kind == "FBX" else bpy.ops.import_scene.gltf
            with contextlib.redirect_stderr(sys.stdout):  # an importer's own traceback: stderr keeps our one line
                result = op(filepath=str(path))
            if "FINISHED" not in result:
                raise RuntimeError(f"returned {sorted(result)}")
    except (RuntimeError, OSError, ValueError) as err:
        raise ValueError(f"--target {path}: Blender's {kind} import failed: {_one_line(err)}") from None
    bpy.context.view_layer.update()  # world matrices of the imported hierarchy, for the placement
    return [obj for obj in bpy.data.objects if obj.name not in before]


def pick_armature(objects: Sequence[bpy.types.Object], name: str | None, path: Path) -> bpy.types.Object:
    """The armature among ``objects``: the one named ``name``, else the only one; ValueError listing the names."""
    arms = sorted((o for o in objects if o.type == "ARMATURE"), key=lambda o: o.name)
    names = ", ".join(o.name for o in arms)
    if name is not None:
        for obj in arms:
            if obj.name == name:
                return obj
        raise ValueError(f"--armature {name}: no armature of that name in {path} "
                         f"({'it has ' + names if arms else 'it has none'})")  # fmt: skip
    if not arms:
        raise ValueError(f"--target {path}: no armature in the file")
    if len(arms) > 1:
        raise ValueError(f"--target {path}: {len(arms)} armatures ({names}); pick one with --armature NAME")
    return arms[0]


def target_mapping(obj: bpy.types.Object, path: Path, mapping_file: Path | None = None) -> dict[str, str] | None:
    """The bone map for character file ``path``'s armature ``obj``: None (the guessed one) unless the file is a
    VRM (its own humanoid table says which bone is which) or ``mapping_file`` (``--mapping``) names bones, which
    then go over the guessed ones. ValueError naming ``--mapping`` for a bad file or a bone ``obj`` lacks."""
    bone_map = None
    if path.suffix.lower() in (".vrm", ".glb"):
        try:
            table = vrm_mapping(path)
        except ValueError:
            table = {}  # a plain glTF: the names are guessed
        table = {j: b for j, b in table.items() if b in obj.data.bones}
        bone_map = {**guess_mapping(obj)[1], **table} if table else None
    if mapping_file is not None:
        try:
            from_file = read_mapping_file(mapping_file)
        except ValueError as err:
            raise ValueError(f"--mapping {err}") from None
        absent = [b for b in from_file.values() if b not in obj.data.bones]
        if absent:
            raise ValueError(f"--mapping {mapping_file}: armature {obj.name!r} has no bone "
                             f"{', '.join(map(repr, absent))}")  # fmt: skip
        bone_map = {**(bone_map or guess_mapping(obj)[1]), **from_file}
    return bone_map


def _target_armature(args: argparse.Namespace) -> tuple[bpy.types.Object, dict[str, str] | None]:
    """(``--target``'s armature in a fresh empty scene, the bone map ``--mapping`` makes, or None: the guessed one),
    checked to be keyable (before any generation)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    obj = pick_armature(import_character(args.target), args.armature, args.target)
    bone_map = target_mapping(obj, args.target, args.mapping)
    try:
        kind = check_target(obj, bone_map)
    except ValueError as err:
        raise ValueError(f"--target {args.target}: armature {obj.name!r}: {err}") from None
    if args.exact_joints and kind != "SMPL22":
        raise ValueError(f"--exact-joints: only for SMPL-22 rigs; {obj.name!r} is retargeted ({kind} bone names)")
    return obj, bone_map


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


def generate_joints(args: argparse.Namespace):  # noqa: ANN201 - a worker_client.Generated
    """The motions for ``--prompt``: ``joints`` (S, T, 22, 3) and the model's foot ``contacts`` (S, T, 4), which
    the foot lock of a retarget (``--target``) uses."""
    from .generate import find_generate_fn

    fn = find_generate_fn(str(args.model) if args.model else "", args.device, worker_python=args.worker_python)
    return fn(request_of(args), _progress)


def _check_args(args: argparse.Namespace) -> None:
    """Every check that needs no file read, before anything runs."""
    if not args.out and not args.export and not args.save_joints:
        raise ValueError("nothing to write: give --out, --export and/or --save-joints")
    for path in args.export:
        export.format_of(path)
    for flag, path, ext in (("--out", args.out, ".blend"), ("--save-joints", args.save_joints, ".npy")):
        if path is not None and (path.suffix.lower() != ext or not path.parent.is_dir()):
            raise ValueError(f"{flag} {path}: expected a {ext} file in an existing folder")
    for path in args.export:
        if not path.parent.is_dir():
            raise FileNotFoundError(f"--export {path}: folder {path.parent} does not exist")
    if args.target is None:
        given = [flag for flag, on in (("--armature", args.armature is not None), ("--replace", args.replace),
                                       ("--no-foot-lock", args.no_foot_lock), ("--mapping", args.mapping is not None))
                 if on]  # fmt: skip
        if given:
            raise ValueError(f"{', '.join(given)}: only with --target (a new SMPL-22 rig has no other armature)")
    elif args.template_rig or args.proxy_mesh:
        flag = "--template-rig" if args.template_rig else "--proxy-mesh"
        raise ValueError(f"{flag}: only without --target (the character's own armature is keyed)")
    if args.joints is not None:
        given = [f"--{k.replace('_', '-')}" for k in GENERATION_FLAGS if getattr(args, k) not in (None, "")]
        if given or args.samples != 1:
            raise ValueError(f"{', '.join(given or ['--samples'])}: only for --prompt, not with --joints")
    else:
        request_of(args)


def _staged(path: Path, staged: list[tuple[Path, Path]]) -> Path:
    """A temporary name beside ``path`` (same extension), renamed to ``path`` once everything is written."""
    tmp = path.with_name(f".{path.stem}.tmp-{uuid.uuid4().hex[:8]}{path.suffix}")
    staged.append((tmp, path))
    return tmp


def run(args: argparse.Namespace, report: object = None) -> list[Path]:
    """Generate or load the motion, key it onto a new rig or the ``--target`` character, write the requested
    files; returns the files written. On any error none of them is written."""
    report = report or (lambda level, msg: print(msg))
    _check_args(args)
    target, bone_map = _target_armature(args) if args.target is not None else (None, None)
    contacts = None  # imported joints: the foot lock finds the contacts in the motion
    if args.prompt is not None:
        joints, contacts = generate_joints(args)
        joints = posemath.check_joints(joints, name="generated joints")
        name = args.name or args.prompt
    else:
        try:
            joints = posemath.check_joints(np.load(args.joints, allow_pickle=False), name=str(args.joints))
        except (OSError, ValueError) as err:
            raise ValueError(f"--joints {args.joints}: {err}") from err
        name = args.name or args.joints.stem
    staged: list[tuple[Path, Path]] = []
    try:
        if args.save_joints:
            np.save(_staged(args.save_joints, staged), joints.astype(np.float32))
        if args.out or args.export:
            _key_and_write(args, target, joints, name, staged, report, contacts=contacts, bone_map=bone_map)
        for tmp, path in staged:
            os.replace(tmp, path)
    finally:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
    for _, path in staged:  # reported by their final names, once all are there
        report({"INFO"}, f"Saved {path}" if path == args.out else f"Wrote {path}")
    return [path for _, path in staged]


def _key_and_write(args: argparse.Namespace, obj: bpy.types.Object | None, joints: np.ndarray, name: str,
                   staged: list[tuple[Path, Path]], report, *, contacts: np.ndarray | None = None,
                   bone_map: dict[str, str] | None = None) -> None:  # fmt: skip
    """Key ``joints`` onto ``obj`` (None: a new SMPL-22 rig fitted to them), export, save the scene (staged);
    ``contacts``, the model's, for the foot lock of a retarget; ``bone_map`` (None: the guessed one) its bones."""
    if obj is None:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        rest = None if args.template_rig else posemath.fit_rest_joints(joints)
        obj = build_rig(bpy.context.scene, rest, name="SMPL22", proxy_mesh=args.proxy_mesh)
    scene = bpy.context.scene
    keyer = motion_keyer(mapping=bone_map, foot_lock=not args.no_foot_lock,
                         exact_joints=args.exact_joints)  # fmt: skip
    keyed = keyer(obj, joints, name=name, scene=scene, in_place=args.in_place, report=report, contacts=contacts)
    if args.replace:
        removed = replace_samples(keyed)
        report({"INFO"}, f"Replaced {len(removed)} earlier sample(s) on {obj.name!r}")
    if args.target is not None and not is_smpl_rig(obj):
        report({"INFO"}, f"Retargeted onto {obj.name!r} (root scale {keyed.actions[0]['mdd_root_scale']:.3f})")
    for path in args.export:
        if len(keyed.actions) == 1:
            export.export_motion(obj, _staged(path, staged), scene=scene, y_up=args.usd_y_up, mapping=bone_map)
            continue
        for k, act in enumerate(keyed.actions):
            out = path.with_name(f"{path.stem}_{k}{path.suffix}")
            export.export_motion(obj, _staged(out, staged), scene=scene, sample=act, y_up=args.usd_y_up,
                                 mapping=bone_map)  # fmt: skip
    if args.out:
        _save_blend(_staged(args.out, staged))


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
