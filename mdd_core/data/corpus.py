"""``mdd corpus``: build the CMU (or Bandai Namco) corpus as a HumanML3D-layout dataset.

The recipe (also in the README, with the statistics of the build):

1. **Takes.** Every CMU trial found under the source folder, in any form (ASF/AMC, and the
   cgspeed MotionBuilder, 3dsMax and Daz BVH conversions; plain or ``.xz``), one take per
   trial: ASF/AMC when present (the original), else MotionBuilder, 3dsMax, Daz BVH. If the
   preferred form fails to import, the next one is tried; failures are reported, not fatal.
2. **Joints.** The project's importers give SMPL-22 joints in metres, Y up; the take is
   resampled to 20 fps from its *true* rate (``cmu/fps.tsv``; every BVH header says 120)
   by taking every (fps/20)-th frame from frame 0, as HumanML3D did.
3. **Windows.** Where HumanML3D cut clips from a trial (``humanml3d_cmu/clips.tsv``), those
   exact 20 fps ranges are the windows (capped at 196 frames), so that HumanML3D's captions
   apply; otherwise the fewest consecutive windows of at most 196 frames, of nearly equal
   length (no frame lost; takes shorter than 40 frames give none). A partial AMC file (frames
   cut at the start, numbered e.g. 120..482) is placed at its own frame numbers, and a clip
   that starts before its first frame is skipped.
4. **Captions**, best first, each tagged with its origin in ``captions.tsv``:
   HumanML3D's human captions for that clip (``humanml3d``), KIT-ML's caption of the take
   when the window covers most of it (``kitml``), CMU's trial description as a sentence
   (``cmu_description``), and phrases derived from the motion (``motion``).
5. **Mirror.** Every window also gets its mirrored copy ``M<id>`` with left/right swapped
   in the captions, as HumanML3D does.
6. **Split by subject**, never by clip: subjects in a fixed pseudo-random order (SHA-1 of
   the subject number) fill the test split to 15 % of the windows, then val to 5 %.
7. Features with :func:`mdd_core.representation.joints_to_features`; ``new_joints`` are
   the joints recovered from the features (as HumanML3D's ``new_joints``).
"""

from __future__ import annotations

import argparse
import hashlib
import re
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mdd_core.data.captions import describe_motion, normalise_cmu_description, swap_left_right
from mdd_core.data.cmu_tables import CMUTables
from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter
from mdd_core.errors import DatasetError, MDDError

MAX_WINDOW = 196
MIN_WINDOW = 40
TARGET_FPS = 20.0
FORM_PREFERENCE = ("amc", "bvh_mb", "bvh_max", "bvh_daz")
TEST_FRACTION, VAL_FRACTION = 0.15, 0.05
KIT_MIN_COVERAGE = 0.6  # a take-level caption is used on a window that covers this much of the take
CMU_LICENCE = (
    "CMU Graphics Lab Motion Capture Database: free for research and for inclusion in commercial "
    "products; the data may not be resold directly, even in converted form."
)
CMU_ACK = (
    "The data used in this project was obtained from mocap.cs.cmu.edu. "
    "The database was created with funding from NSF EIA-0196217."
)
_TRIAL = re.compile(r"^(\d+)_(\d+)")


@dataclass
class Take:
    trial: str
    subject: str
    files: dict[str, Path] = field(default_factory=dict)  # form -> file


def _form_of(path: Path) -> str:
    name = path.name.lower()
    if name.endswith((".amc", ".amc.xz")):
        return "amc"
    parts = [p.lower() for p in path.parts]
    for form in ("bvh_mb", "bvh_max", "bvh_daz"):
        if form in parts:
            return form
    return "bvh"  # a user's BVH folder: the rig is detected from the joint names


def discover_takes(root: Path) -> dict[str, Take]:
    """Find CMU takes under ``root`` (``../shared/data/cmu`` or a user's own CMU copy)."""
    takes: dict[str, Take] = {}
    patterns = ("*.amc", "*.amc.xz", "*.bvh", "*.bvh.xz")
    for pattern in patterns:
        for path in sorted(root.rglob(pattern)):
            if "testdata" in path.parts:  # duplicates of bulk files
                continue
            m = _TRIAL.match(path.name)
            if not m:
                continue
            trial = f"{int(m.group(1)):02d}_{int(m.group(2)):02d}"
            take = takes.setdefault(trial, Take(trial, f"{int(m.group(1)):02d}"))
            take.files.setdefault(_form_of(path), path)
    return dict(sorted(takes.items()))


def load_take_joints(take: Take, fps_table: dict[str, float]) -> tuple[np.ndarray, str, Path, float, int]:
    """SMPL-22 joints at 20 fps for one take, trying forms in order of preference.

    Returns (joints, form, path, native fps, start frame): ``joints[0]`` is 20 fps frame
    ``start frame`` of the whole take (non-zero for an AMC file cut at the start)."""
    from mdd_core.mocap import import_file  # the importers find the ASF beside an AMC themselves

    fps = fps_table.get(take.trial)
    errors = []
    forms = [f for f in FORM_PREFERENCE if f in take.files] + [f for f in take.files if f not in FORM_PREFERENCE]
    for form in forms:
        path = take.files[form]
        try:
            imported = import_file(path, fps=fps)
            return imported.joints, form, path, imported.source_fps, imported.start_frame
        except (MDDError, ValueError, OSError) as exc:
            errors.append(str(exc).splitlines()[0])
    raise DatasetError(f"trial {take.trial}: no form could be imported ({'; '.join(errors)})")


def _windows(n_frames: int, clips: list | None, first: int = 0) -> list[tuple[int, int, str | None]]:
    """(start, end, HumanML3D id) ranges in 20 fps frames of the whole take; the joints held cover
    frames ``first .. first + n_frames``. A clip that starts before ``first`` is skipped (its start is
    not in the file), one that runs past the end is cut there."""
    if clips:
        out = []
        for clip in clips:
            if clip.start < first:
                continue
            end = min(clip.end, first + n_frames, clip.start + MAX_WINDOW)
            if end - clip.start >= MIN_WINDOW:
                out.append((clip.start, end, clip.humanml_id))
        if out:
            return out
    from mdd_core.mocap import window_bounds  # fewest near-equal windows, no frame lost

    return [(first + start, first + end, None) for start, end in window_bounds(n_frames, MAX_WINDOW, MIN_WINDOW)]


def assign_splits(subject_windows: dict[str, int]) -> dict[str, str]:
    """Subjects -> split, filling test then val in a fixed pseudo-random subject order."""
    order = sorted(subject_windows, key=lambda s: hashlib.sha1(f"mdd-cmu-{s}".encode()).hexdigest())
    total = sum(subject_windows.values())
    splits, test, val = {}, 0, 0
    for subject in order:
        n = subject_windows[subject]
        if test < TEST_FRACTION * total:
            splits[subject], test = "test", test + n
        elif val < VAL_FRACTION * total:
            splits[subject], val = "val", val + n
        else:
            splits[subject] = "train"
    return splits


def _captions_for_window(
    tables: CMUTables, trial: str, humanml_id: str | None, joints: np.ndarray, take_frames: int
) -> list[tuple[str, Caption]]:
    out: list[tuple[str, Caption]] = []
    duration = len(joints) / TARGET_FPS
    if humanml_id:
        for text, start, end, clip_dur in tables.humanml3d_captions.get(humanml_id, []):
            whole = start <= 0.05 and end >= clip_dur - 0.05
            cap = Caption(text.strip()) if whole else Caption(text.strip(), start=start, end=min(end, duration))
            out.append(("humanml3d", cap))
    if len(joints) >= KIT_MIN_COVERAGE * take_frames:
        for text, _start, _end in tables.kitml_captions.get(trial, []):
            out.append(("kitml", Caption(text.strip())))
    sentence = normalise_cmu_description(tables.descriptions.get(trial, ""))
    if sentence:
        out.append(("cmu_description", Caption(sentence)))
    for text in describe_motion(joints, fps=TARGET_FPS):
        out.append(("motion", Caption(text)))
    return out


_TAGGER = None


def _tag(captions: list[tuple[str, Caption]]) -> list[tuple[str, Caption]]:
    """Add HumanML3D's 'word/POS' tokens. The corpus uses the offline lexicon tagger: it needs no
    third-party model download and is deterministic; the evaluator trained on the corpus sees the same tags."""
    global _TAGGER
    from mdd_core.evaluation.pos import caption_tokens, get_tagger

    if _TAGGER is None:
        _TAGGER = get_tagger("lexicon")
    return [(o, Caption(c.text, tuple(caption_tokens(c.text, _TAGGER)), c.start, c.end)) for o, c in captions]


def build_cmu_corpus(
    data_root: Path,
    out: Path,
    *,
    overwrite: bool = False,
    mirror: bool = True,
    limit: int | None = None,
    takes_per_subject: int | None = None,
) -> dict:
    """Build the CMU corpus from ``data_root`` (holding ``cmu/`` and the caption tables, or a bare CMU copy).

    ``limit`` keeps the first N takes, ``takes_per_subject`` the first N takes of every subject
    (quick builds for checks and tests that still have several subjects to split)."""
    from mdd_core.representation import features_to_joints, joints_to_features, mirror_joints

    cmu_root = data_root / "cmu" if (data_root / "cmu").is_dir() else data_root
    tables = CMUTables.load(data_root)
    takes = discover_takes(cmu_root)
    if not takes:
        raise DatasetError(f"{cmu_root}: no CMU takes (NN_NN.amc / .bvh, optionally .xz) found")
    if takes_per_subject:
        seen: Counter = Counter()
        kept = {}
        for trial, take in takes.items():
            if seen[take.subject] < takes_per_subject:
                kept[trial] = take
                seen[take.subject] += 1
        takes = kept
    if limit:
        takes = dict(list(takes.items())[:limit])

    loaded, failures = {}, []
    for trial, take in tqdm(takes.items(), desc="importing takes", unit="take"):
        try:
            if trial not in tables.fps:
                print(f"warning: trial {trial}: true frame rate unknown, assuming the file's own", file=sys.stderr)
            loaded[trial] = load_take_joints(take, tables.fps)
        except MDDError as exc:
            failures.append(str(exc))

    windows: dict[str, list] = {}
    for trial, (joints, _form, _path, _fps, first) in loaded.items():
        windows[trial] = _windows(len(joints), tables.clips.get(trial), first)
    per_subject = Counter()
    for trial, wins in windows.items():
        per_subject[takes[trial].subject] += len(wins)
    splits = assign_splits(dict(per_subject))

    info = DatasetInfo(
        name="cmu", source="CMU Graphics Lab Motion Capture Database", caption_kind="curated",
        licence=CMU_LICENCE, commercial_use=True, acknowledgement=CMU_ACK,
        description="CMU mocap takes as SMPL-22 HumanML3D features; captions from HumanML3D, KIT-ML, CMU "
        "descriptions and the motion itself (origins in captions.tsv).",
    )  # fmt: skip
    writer = DatasetWriter(out, info, overwrite=overwrite)
    index_rows = ["clip_id\ttrial\tsubject\tform\tfile\tnative_fps\tstart_20fps\tend_20fps\thumanml3d_id\tsplit"]
    caption_rows = ["clip_id\tcaption_no\torigin\tcaption"]
    origins: Counter = Counter()
    vocabulary: set[str] = set()
    frames_total = 0
    try:
        for trial, (joints, form, path, native_fps, first) in tqdm(loaded.items(), desc="writing clips", unit="take"):
            subject = takes[trial].subject
            split = splits[subject]
            for k, (start, end, humanml_id) in enumerate(windows[trial]):
                window = joints[start - first : end - first]
                feats = joints_to_features(window)
                canonical = features_to_joints(feats)  # floor at 0, facing +Z: what describe_motion expects
                captions = _tag(_captions_for_window(tables, trial, humanml_id, canonical, len(joints)))
                variants = [(f"{trial}_{k:02d}", window, captions)]
                if mirror:
                    mirrored = [(o, Caption(swap_left_right(c.text), (), c.start, c.end)) for o, c in captions]
                    variants.append((f"M{trial}_{k:02d}", mirror_joints(window), _tag(mirrored)))
                for clip_id, clip_joints, clip_caps in variants:
                    f = feats if clip_joints is window else joints_to_features(clip_joints)
                    writer.add(clip_id, f, features_to_joints(f), [c for _, c in clip_caps], split)
                    index_rows.append(
                        f"{clip_id}\t{trial}\t{subject}\t{form}\t{path.name}\t{native_fps:g}\t{start}\t{end}\t"
                        f"{humanml_id or ''}\t{split}"
                    )
                    for n, (origin, cap) in enumerate(clip_caps):
                        caption_rows.append(f"{clip_id}\t{n}\t{origin}\t{cap.text}")
                        origins[origin] += 1
                        vocabulary.update(re.findall(r"[a-z']+", cap.text.lower()))
                    if clip_joints is window:  # count each take's motion once, not its mirror
                        frames_total += len(f)
        n_clips = sum(len(v) for v in writer.splits.values())
        stats = {
            "takes_found": len(takes),
            "takes_imported": len(loaded),
            "takes_failed": len(failures),
            "clips": n_clips,
            "clips_per_split": {s: len(v) for s, v in writer.splits.items()},
            "subjects_per_split": dict(Counter(splits.values())),
            "minutes_without_mirrors": round(frames_total / TARGET_FPS / 60, 2),
            "captions": sum(origins.values()),
            "captions_per_clip": round(sum(origins.values()) / max(n_clips, 1), 2),
            "captions_by_origin": dict(origins),
            "vocabulary": len(vocabulary),
            "forms": dict(Counter(form for _, form, _, _, _ in loaded.values())),
        }
        writer.info.statistics = stats
        writer.finish(
            extra_files={
                "corpus_index.tsv": "\n".join(index_rows) + "\n",
                "captions.tsv": "\n".join(caption_rows) + "\n",
                "failures.txt": "".join(f"{line}\n" for line in failures),
            }
        )
    except BaseException:
        writer.abort()
        raise
    return {"statistics": stats, "failures": failures}


# --- Bandai Namco Research Motion Dataset (CC BY-NC 4.0: never in a shipped model) ---------
BANDAI_CONTENT = {
    "walk": "walks", "run": "runs", "dash": "dashes forward", "walk-back": "walks backwards",
    "walk-left": "walks to the left", "walk-right": "walks to the right", "bow": "bows",
    "bye": "waves goodbye", "byebye": "waves goodbye with both hands", "guide": "gestures to show the way",
    "respond": "responds with a gesture", "call": "calls someone over with a hand gesture", "punch": "punches",
    "kick": "kicks", "slash": "slashes with a sword", "dance-long": "dances", "dance-short": "dances",
    "walk-turn-left": "walks and turns left", "walk-turn-right": "walks and turns right",
    "wave-both-hands": "waves both hands", "wave-left-hand": "waves the left hand",
    "wave-right-hand": "waves the right hand", "raise-up-both-hands": "raises both hands",
    "raise-up-left-hand": "raises the left hand", "raise-up-right-hand": "raises the right hand",
}  # fmt: skip
BANDAI_STYLE = {
    "normal": "", "happy": "happily", "sad": "sadly", "angry": "angrily", "proud": "proudly",
    "not-confident": "without confidence", "masculinity": "in a masculine way", "masculine": "in a masculine way",
    "feminine": "in a feminine way", "childish": "like a child", "old": "like an old person",
    "elderly": "like an elderly person", "tired": ", tired", "exhausted": ", exhausted",
    "active": "energetically", "musical": "as in a musical", "giant": "like a giant", "chimpira": "like a thug",
    "youthful": "in a youthful way",
}  # fmt: skip
BANDAI_LICENCE = "CC BY-NC 4.0 (Bandai Namco Research Inc.): non-commercial use only"
BANDAI_ACK = (
    "Bandai Namco Research Motion Dataset; Kobayashi, Liao, Inoue, Yojima, Takahashi, "
    "'Motion Capture Dataset for Practical Use of AI-based Motion Editing and Stylization', arXiv:2306.08861 (2023)."
)


def bandai_captions(content: str, style: str) -> list[str]:
    """'walk-back', 'tired' -> ['a person walks backwards, tired.', 'a person walks backwards.']"""
    verb = BANDAI_CONTENT.get(content, f"performs {content.replace('-', ' ')}")
    manner = BANDAI_STYLE.get(style, f"in a {style.replace('-', ' ')} way")
    base = f"a person {verb}"
    if not manner:
        return [base + "."]
    return [(base + manner if manner.startswith(",") else f"{base} {manner}") + ".", base + "."]


def build_bandai_corpus(root: Path, out: Path, *, overwrite: bool = False, mirror: bool = True) -> dict:
    """Bandai Namco BVH takes (``dataset-*/data/*.bvh`` with their JSON labels), tagged non-commercial.

    The actors are not identified per file, so splits are by take (a fixed hash of the file name)."""
    import json

    from mdd_core.mocap import import_file
    from mdd_core.representation import features_to_joints, joints_to_features, mirror_joints

    files = sorted(root.rglob("dataset-*/data/*.bvh"))
    if not files:
        raise DatasetError(f"{root}: no Bandai Namco files (dataset-*/data/*.bvh) found")
    info = DatasetInfo(
        name="bandai_namco", source="Bandai Namco Research Motion Dataset", caption_kind="curated",
        licence=BANDAI_LICENCE, commercial_use=False, acknowledgement=BANDAI_ACK,
        description="Bandai Namco takes as SMPL-22 HumanML3D features; captions from the content and style labels.",
    )  # fmt: skip
    writer = DatasetWriter(out, info, overwrite=overwrite)
    failures: list[str] = []
    try:
        for path in tqdm(files, desc="importing takes", unit="take"):
            dataset_dir = path.parent.parent
            try:
                labels = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
                contents = (dataset_dir / "cfg" / "content_label.txt").read_text(encoding="utf-8").split()
                styles = (dataset_dir / "cfg" / "style_label.txt").read_text(encoding="utf-8").split()
                content = contents[labels["content"]].split("_", 1)[1]
                style = styles[labels["style"]].split("_", 1)[1]
                joints = import_file(path).joints
            except (MDDError, OSError, KeyError, IndexError, ValueError) as exc:
                failures.append(f"{path}: {str(exc).splitlines()[0]}")
                continue
            h = int(hashlib.sha1(path.name.encode()).hexdigest(), 16) % 100
            split = "test" if h < 15 else ("val" if h < 20 else "train")
            texts = bandai_captions(content, style)
            for k, (start, end, _) in enumerate(_windows(len(joints), None)):
                window = joints[start:end]
                stem = path.stem
                variants = [(f"{stem}_{k:02d}", window, texts)]
                if mirror:
                    variants.append((f"M{stem}_{k:02d}", mirror_joints(window), [swap_left_right(t) for t in texts]))
                for clip_id, clip_joints, clip_texts in variants:
                    feats = joints_to_features(clip_joints)
                    caps = [c for _, c in _tag([("bandai_labels", Caption(t)) for t in clip_texts])]
                    writer.add(clip_id, feats, features_to_joints(feats), caps, split)
        writer.info.statistics = {
            "takes_found": len(files),
            "takes_failed": len(failures),
            "clips_per_split": {s: len(v) for s, v in writer.splits.items()},
        }
        writer.finish(extra_files={"failures.txt": "".join(f"{line}\n" for line in failures)})
    except BaseException:
        writer.abort()
        raise
    return {"statistics": writer.info.statistics, "failures": failures}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--data", type=Path, default=Path("../shared/data"),
        help="folder with cmu/ (and humanml3d_cmu/, kitml_cmu/), or a CMU copy (default: %(default)s)",
    )  # fmt: skip
    parser.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    parser.add_argument(
        "--source", choices=("cmu", "bandai"), default="cmu",
        help="which corpus (default: %(default)s); bandai is CC BY-NC 4.0 and is tagged non-commercial",
    )  # fmt: skip
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    parser.add_argument("--no-mirror", action="store_true", help="do not add mirrored 'M' copies")
    parser.add_argument("--limit", type=int, default=None, help="only the first N takes (for quick checks)")
    parser.add_argument("--takes-per-subject", type=int, default=None, help="only the first N takes of each subject")


def run(args: argparse.Namespace) -> int:
    if not args.data.is_dir():
        raise DatasetError(f"--data {args.data}: folder not found")
    if args.source == "bandai":
        root = args.data / "bandai_namco" if (args.data / "bandai_namco").is_dir() else args.data
        result = build_bandai_corpus(root, args.out, overwrite=args.overwrite, mirror=not args.no_mirror)
        print("note: the Bandai Namco corpus is CC BY-NC 4.0; a model trained on it is non-commercial", file=sys.stderr)
    else:
        result = build_cmu_corpus(
            args.data, args.out, overwrite=args.overwrite, mirror=not args.no_mirror, limit=args.limit,
            takes_per_subject=args.takes_per_subject,
        )  # fmt: skip
    for line in result["failures"]:
        print(f"failed: {line}", file=sys.stderr)
    stats = result["statistics"]
    n_clips = sum(stats["clips_per_split"].values())
    print(f"wrote {args.out}: {n_clips} clips ({stats['clips_per_split']}), {len(result['failures'])} takes failed")
    return 0
