"""``mdd import``: a HumanML3D-layout dataset from any folder of mocap files plus captions.

Captions come from a TSV file with lines ``name<TAB>caption[<TAB>start_s<TAB>end_s]``, where
``name`` is the file name without its extensions (``02_03`` for ``02_03.bvh.xz``). A file
without a caption gets phrases derived from its motion (origin ``motion``) unless
``--require-captions`` is given. Splits are by subject, the part of the name matched by
``--subject-regex`` (default: the text before the first underscore), never by clip.

A file that fails to import is reported on stderr in one line and skipped; nothing is
written for it, and the rest goes on; ``failures.txt`` in the dataset names each such file,
and each file too short to give a clip. The dataset folder appears only when all is done.

Import options (``--rig``, ``--mapping``, ``--unit``, ``--up``, ``--forward``,
``--tpose-frame``/``--no-tpose-frame``, ``--fps``, ``--floor``) apply to every file; what was
detected or inferred for each file (rig and joint matches, up axis, units) is printed on
stderr: every time with ``--verbose``, else each finding the first time it is made.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from collections import Counter
from pathlib import Path

from tqdm import tqdm

from mdd_core.data.captions import describe_motion, swap_left_right
from mdd_core.data.corpus import _tag, _windows, assign_splits
from mdd_core.data.humanml3d import CAPTION_KINDS, Caption, DatasetInfo, DatasetWriter
from mdd_core.errors import DatasetError, MDDError

MOCAP_SUFFIXES = (".bvh", ".amc", ".bvh.xz", ".amc.xz")


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".xz", ".bvh", ".amc"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    return name


def find_mocap_files(inputs: list[Path]) -> list[Path]:
    files: list[Path] = []
    for item in inputs:
        if item.is_dir():
            files += sorted(p for p in item.rglob("*") if p.name.lower().endswith(MOCAP_SUFFIXES))
        elif item.is_file():
            files.append(item)
        else:
            raise DatasetError(f"{item}: no such file or folder")
    return files


def read_caption_table(path: Path) -> dict[str, list[Caption]]:
    table: dict[str, list[Caption]] = {}
    with path.open(encoding="utf-8", newline="") as f:
        for n, row in enumerate(csv.reader(f, delimiter="\t"), start=1):
            if not row or row[0].startswith("#"):
                continue
            if len(row) not in (2, 4):
                raise DatasetError(f"{path}:{n}: expected 'name, caption[, start, end]' (tabs), got {len(row)} fields")
            start = end = 0.0
            if len(row) == 4:
                try:
                    start, end = float(row[2]), float(row[3])
                except ValueError:
                    raise DatasetError(f"{path}:{n}: start/end must be seconds, got {row[2]!r}, {row[3]!r}") from None
            table.setdefault(row[0], []).append(Caption(row[1].strip(), start=start, end=end))
    return table


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("inputs", nargs="+", type=Path, help="mocap files (BVH, ASF/AMC, optionally .xz) or folders")
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument("--captions", type=Path, help="TSV: name, caption[, start_s, end_s]")
    parser.add_argument("--fps", type=float, help="true frame rate of the files (default: the file's own)")
    parser.add_argument("--name", help="dataset name (default: the output folder's name)")
    parser.add_argument("--caption-kind", choices=CAPTION_KINDS, default="curated", help="curated or automatic")
    parser.add_argument("--licence", default="unknown", help="licence of the motion data")
    parser.add_argument("--commercial", action="store_true", help="the data's licence allows commercial use")
    parser.add_argument("--subject-regex", default=r"^([^_]+)", help="subject = group 1 of this on the file name")
    parser.add_argument("--require-captions", action="store_true", help="fail files that have no caption")
    parser.add_argument("--no-mirror", action="store_true", help="do not add mirrored 'M' copies")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    add_import_options(parser)


def add_import_options(parser: argparse.ArgumentParser) -> None:
    """The options of :func:`mdd_core.mocap.import_file` (``--fps`` is added by the caller)."""
    from mdd_core.mocap.rigs import PRESETS

    g = parser.add_argument_group("mocap import")
    g.add_argument("--rig", help=f"rig preset ({', '.join(PRESETS)}) or 'auto' (match by names and hierarchy)")
    g.add_argument("--mapping", type=Path, help="file of 'SMPL_joint source_joint' lines (or JSON) to map joints")
    g.add_argument("--unit", help="metres per file unit, or m, cm, mm, inch, ft (default: preset's or inferred)")
    g.add_argument("--up", default="auto", help="the files' up axis: y, z (or -y, -z, x, -x) or auto (default)")
    g.add_argument("--forward", choices=("+z", "-z", "+x", "-x"), help="the direction the subject faces, turned to +z")
    g.add_argument("--tpose-frame", dest="tpose_frame", action="store_true", default=None,
                   help="frame 0 is an added T-pose: drop it (default: if the rig adds one and frame 0 is a rest pose)")
    g.add_argument("--no-tpose-frame", dest="tpose_frame", action="store_false", help="keep frame 0")
    g.add_argument("--floor", action="store_true", help="put the lowest foot joint of each take at height 0")
    g.add_argument("--verbose", action="store_true", help="print what was detected or inferred for every file")


def import_options(args: argparse.Namespace) -> dict:
    """``import_file`` keyword arguments from the parsed options."""
    return {
        "fps": args.fps, "rig": args.rig, "mapping": args.mapping, "unit": args.unit, "up": args.up,
        "forward": args.forward, "tpose_frame": args.tpose_frame, "floor": args.floor,
    }  # fmt: skip


def run(args: argparse.Namespace) -> int:
    from mdd_core.mocap import import_file
    from mdd_core.representation import features_to_joints, joints_to_features, mirror_joints

    files = find_mocap_files(args.inputs)
    if not files:
        raise DatasetError(f"{', '.join(map(str, args.inputs))}: no mocap files (.bvh, .amc, optionally .xz) found")
    captions = read_caption_table(args.captions) if args.captions else {}
    try:
        subject_re = re.compile(args.subject_regex)
    except re.error as exc:
        raise DatasetError(f"--subject-regex {args.subject_regex!r}: {exc}") from None

    if args.mapping is not None and not args.mapping.is_file():
        raise DatasetError(f"--mapping {args.mapping}: no such file")
    _check_options(args)
    options = import_options(args)
    loaded, failures, skipped, notes_seen = {}, [], [], set()
    for path in tqdm(files, desc="importing", unit="file"):
        stem = _stem(path)
        if stem in loaded:  # the same take in another form: one take per name
            skipped.append(f"{path}: same name as {loaded[stem][0]}, skipped")
            continue
        try:
            if args.require_captions and stem not in captions:
                raise DatasetError(f"{path}: no caption for {stem!r} in {args.captions}")
            imported = import_file(path, **options)
        except MDDError as exc:
            failures.append(_one_line(str(exc)))
            continue
        except Exception as exc:  # a bug must not stop the import: reported with its type, the file skipped
            failures.append(_one_line(f"{path}: {exc.__class__.__name__}: {exc}"))
            continue
        loaded[stem] = (path, imported.joints)
        for note in imported.notes:
            kind = re.sub(r"[-+]?\d[\d.]*", "#", note)  # the same finding with other figures is not news
            if args.verbose or kind not in notes_seen:
                tqdm.write(f"{path}: {note}", file=sys.stderr)
                notes_seen.add(kind)
    if not loaded:
        for line in failures:
            print(f"failed: {line}", file=sys.stderr)
        raise DatasetError(f"{args.out}: no file could be imported")

    def subject_of(stem: str) -> str:
        m = subject_re.search(stem)
        return m.group(1) if m and m.groups() else stem

    windows = {stem: _windows(len(j), None) for stem, (_, j) in loaded.items()}
    no_clip = [
        f"{path}: no clip: {len(j)} frames at 20 fps ({len(j) / 20:.1f} s), shorter than the 40-frame minimum"
        for stem, (path, j) in loaded.items() if not windows[stem]
    ]  # fmt: skip
    per_subject: Counter = Counter()
    for stem, wins in windows.items():
        per_subject[subject_of(stem)] += len(wins)
    splits = assign_splits(dict(per_subject))
    info = DatasetInfo(
        name=args.name or args.out.name, source="mdd import", caption_kind=args.caption_kind,
        licence=args.licence, commercial_use=args.commercial,
    )  # fmt: skip
    writer = DatasetWriter(args.out, info, overwrite=args.overwrite)
    try:
        for stem, (_path, joints) in loaded.items():
            for k, (start, end, _) in enumerate(windows[stem]):
                window = joints[start:end]
                feats = joints_to_features(window)
                caps = list(captions.get(stem, [])) or [Caption(t) for t in describe_motion(features_to_joints(feats))]
                variants = [(f"{stem}_{k:02d}", feats, caps)]
                if not args.no_mirror:
                    mirrored = [Caption(swap_left_right(c.text), (), c.start, c.end) for c in caps]
                    variants.append((f"M{stem}_{k:02d}", joints_to_features(mirror_joints(window)), mirrored))
                for clip_id, f, clip_caps in variants:
                    tagged = [c for _, c in _tag([("", c) for c in clip_caps])]
                    writer.add(clip_id, f, features_to_joints(f), tagged, splits[subject_of(stem)])
        writer.finish(extra_files={"failures.txt": "".join(f"{line}\n" for line in failures + no_clip)})
    except BaseException:
        writer.abort()
        raise
    for line in skipped:
        print(f"note: {line}", file=sys.stderr)
    for line in failures:
        print(f"failed: {line}", file=sys.stderr)
    for line in no_clip:
        print(f"note: {line}", file=sys.stderr)
    n = sum(len(v) for v in writer.splits.values())
    used = len(loaded) - len(no_clip)
    print(f"wrote {args.out}: {n} clips from {used} files ({len(no_clip)} imported but too short for a clip, "
          f"{len(failures)} failed)")  # fmt: skip
    return 0


def _check_options(args: argparse.Namespace) -> None:
    """Options that would fail every file fail once, up front."""
    from mdd_core.mocap.axes import normalise_axis
    from mdd_core.mocap.convert import parse_unit
    from mdd_core.mocap.rigs import PRESETS

    if args.rig is not None and args.rig != "auto" and args.rig not in PRESETS:
        raise DatasetError(f"--rig {args.rig!r}: unknown preset, expected auto or one of {', '.join(PRESETS)}")
    if args.up != "auto":
        try:
            normalise_axis(args.up)
        except ValueError as exc:
            raise DatasetError(f"--up: {exc}") from None
    if args.unit is not None:
        try:
            parse_unit("--unit", args.unit)
        except MDDError as exc:
            raise DatasetError(str(exc).removeprefix("--unit: ")) from None


def _one_line(text: str, limit: int = 500) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."
