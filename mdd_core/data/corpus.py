"""``mdd corpus``: build the CMU + HDM05 + ACCAD (or CMU alone, or Bandai Namco) corpus as a HumanML3D-layout dataset.

HDM05 and ACCAD (labelled sets: :mod:`mdd_core.data.labelled_sets`) enter the same dataset, each
split on its own (HDM05 by actor, ACCAD by take), captioned from their action labels
(:mod:`mdd_core.data.label_captions`) and the motion; every clip's source and licence are in
``corpus_index.tsv`` and the licence summary is ``dataset.json``'s ``sources``.

The CMU recipe (also in the README, with the statistics of the build):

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
from tqdm import tqdm

from mdd_core.data.captions import describe_motion, normalise_cmu_description, swap_left_right
from mdd_core.data.cmu_tables import CMUTables
from mdd_core.data.humanml3d import SPLITS, Caption, DatasetInfo, DatasetWriter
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
LABELLED_SOURCES = ("hdm05", "accad")  # mdd_core.data.labelled_sets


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


def assign_splits(subject_windows: dict[str, int], salt: str = "mdd-cmu") -> dict[str, str]:
    """Subjects -> split, filling test then val in a fixed pseudo-random subject order (``salt`` per source)."""
    order = sorted(subject_windows, key=lambda s: hashlib.sha1(f"{salt}-{s}".encode()).hexdigest())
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


def _label_and_motion_captions(origin: str, texts: list[str], joints: np.ndarray) -> list[tuple[str, Caption]]:
    """An HDM05/ACCAD window's captions: its label sentences, then phrases derived from the motion."""
    out = [(origin, Caption(t)) for t in texts]
    return out + [("motion", Caption(t)) for t in describe_motion(joints, fps=TARGET_FPS)]


_TAGGER = None


def _tag(captions: list[tuple[str, Caption]]) -> list[tuple[str, Caption]]:
    """Add HumanML3D's 'word/POS' tokens. The corpus uses the offline lexicon tagger: it needs no
    third-party model download and is deterministic; the evaluator trained on the corpus sees the same tags."""
    global _TAGGER
    from mdd_core.data.pos import caption_tokens, get_tagger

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
    """Build the CMU corpus alone from ``data_root`` (holding ``cmu/`` and the caption tables, or a bare CMU copy).

    ``limit`` keeps the first N takes, ``takes_per_subject`` the first N takes of every subject
    (quick builds for checks and tests that still have several subjects to split)."""
    return build_corpus(data_root, out, sources=("cmu",), overwrite=overwrite, mirror=mirror, limit=limit,
                        takes_per_subject=takes_per_subject)  # fmt: skip


def held_sources(data_root: Path) -> tuple[str, ...]:
    """The sources ``mdd corpus`` builds by default: CMU, plus HDM05 and ACCAD where ``data_root`` holds them."""
    return ("cmu",) + tuple(s for s in LABELLED_SOURCES if (data_root / s).is_dir())


def build_corpus(
    data_root: Path,
    out: Path,
    *,
    sources: Sequence[str] = ("cmu", *LABELLED_SOURCES),
    overwrite: bool = False,
    mirror: bool = True,
    limit: int | None = None,
    takes_per_subject: int | None = None,
) -> dict:
    """Build one dataset from CMU (``data_root/cmu`` or a bare CMU copy) and the labelled sets
    (``data_root/hdm05``, ``data_root/accad``; see :mod:`mdd_core.data.labelled_sets`).

    Each source is split on its own (CMU and HDM05 by subject, ACCAD by take), so CMU's splits do not
    depend on what else is built. ``limit`` and ``takes_per_subject`` apply to CMU's takes."""
    from mdd_core.data.labelled_sets import SOURCE_LICENCES, load_labelled_set
    from mdd_core.representation import features_to_joints, joints_to_features, mirror_joints

    unknown = [s for s in sources if s not in ("cmu", *LABELLED_SOURCES)]
    if unknown or not sources:
        raise DatasetError(f"sources {list(sources)}: expected some of cmu, {', '.join(LABELLED_SOURCES)}")
    takes: dict[str, Take] = {}
    tables = CMUTables.load(data_root) if "cmu" in sources else CMUTables({}, {}, {}, {}, {})
    if "cmu" in sources:
        cmu_root = data_root / "cmu" if (data_root / "cmu").is_dir() else data_root
        takes = discover_takes(cmu_root)
    if "cmu" in sources and not takes:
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
    for trial, take in tqdm(takes.items(), desc="importing CMU takes", unit="take", disable=not takes):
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

    labelled = {}
    for src in (s for s in LABELLED_SOURCES if s in sources):
        root = data_root / src if (data_root / src).is_dir() else data_root
        labelled[src] = load_labelled_set(src, root)
        failures.extend(labelled[src].failures)
    labelled_splits = {
        src: assign_splits(dict(Counter(w.split_unit for w in ls.windows)), salt=f"mdd-{src}")
        for src, ls in labelled.items()
    }

    writer = DatasetWriter(out, _dataset_info(sources, SOURCE_LICENCES), overwrite=overwrite)
    index_rows = ["clip_id\ttrial\tsubject\tform\tfile\tnative_fps\tstart_20fps\tend_20fps\thumanml3d_id\tsplit"
                  "\tsource\tlicence\tsplit_unit"]  # fmt: skip
    caption_rows = ["clip_id\tcaption_no\torigin\tcaption"]
    origins: Counter = Counter()
    vocabulary: set[str] = set()
    per_source = {s: Counter() for s in sources}

    def emit(base_id: str, window: np.ndarray, captions_of, split: str, source: str, row: str, unit: str) -> None:
        """Write one window and its mirror; ``captions_of(canonical joints)`` gives its (origin, Caption) list."""
        feats = joints_to_features(window)
        canonical = features_to_joints(feats)  # floor at 0, facing +Z: what describe_motion expects
        captions = _tag(captions_of(canonical))
        variants = [(base_id, window, captions)]
        if mirror:
            mirrored = [(o, Caption(swap_left_right(c.text), (), c.start, c.end)) for o, c in captions]
            variants.append((f"M{base_id}", mirror_joints(window), _tag(mirrored)))
        tag = SOURCE_LICENCES[source].tag
        for clip_id, clip_joints, clip_caps in variants:
            f = feats if clip_joints is window else joints_to_features(clip_joints)
            writer.add(clip_id, f, features_to_joints(f), [c for _, c in clip_caps], split)
            index_rows.append(f"{clip_id}\t{row}\t{split}\t{source}\t{tag}\t{unit}")
            for n, (origin, cap) in enumerate(clip_caps):
                caption_rows.append(f"{clip_id}\t{n}\t{origin}\t{cap.text}")
                origins[origin] += 1
                vocabulary.update(re.findall(r"[a-z']+", cap.text.lower()))
            per_source[source].update({"clips": 1, "captions": len(clip_caps), f"clips_{split}": 1})
            if clip_joints is window:  # count each take's motion once, not its mirror
                per_source[source]["frames"] += len(f)

    try:
        for trial, (joints, form, path, native_fps, first) in tqdm(
            loaded.items(), desc="writing CMU clips", unit="take", disable=not loaded
        ):
            subject = takes[trial].subject
            for k, (start, end, humanml_id) in enumerate(windows[trial]):
                row = f"{trial}\t{subject}\t{form}\t{path.name}\t{native_fps:g}\t{start}\t{end}\t{humanml_id or ''}"
                captions_of = partial(_captions_for_window, tables, trial, humanml_id, take_frames=len(joints))
                window = joints[start - first : end - first]
                emit(f"{trial}_{k:02d}", window, captions_of, splits[subject], "cmu", row, subject)
        for src, ls in labelled.items():
            per_take: Counter = Counter()
            for w in tqdm(ls.windows, desc=f"writing {src} clips", unit="clip"):
                k = per_take[w.clip_stem]
                per_take[w.clip_stem] += 1
                row = f"{w.take_id}\t{w.subject}\t{w.form}\t{w.file}\t{w.native_fps:g}\t{w.start}\t{w.end}\t"
                captions_of = partial(_label_and_motion_captions, f"{src}_label", w.captions)
                split = labelled_splits[src][w.split_unit]
                emit(f"{w.clip_stem}_{k:02d}", w.joints, captions_of, split, src, row, w.split_unit)
        n_clips = sum(len(v) for v in writer.splits.values())
        frames_total = sum(c["frames"] for c in per_source.values())
        stats = {
            "sources": list(sources),
            "takes_found": len(takes) + sum(ls.takes_found for ls in labelled.values()),
            "takes_imported": len(loaded) + sum(ls.takes_imported for ls in labelled.values()),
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
            "per_source": {
                s: {"clips": c["clips"], "minutes_without_mirrors": round(c["frames"] / TARGET_FPS / 60, 2),
                    "captions": c["captions"], "clips_per_split": {k: c[f"clips_{k}"] for k in SPLITS},
                    "split_units_per_split": dict(Counter((labelled_splits.get(s) or splits).values()))}
                | ({"files": labelled[s].takes_found, "files_imported": labelled[s].takes_imported,
                    "takes_after_joining": labelled[s].takes_joined, "takes_too_short": labelled[s].too_short}
                   if s in labelled else {"takes": len(loaded)})
                for s, c in per_source.items()
            },
        }  # fmt: skip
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


def _dataset_info(sources: Sequence[str], licences: dict) -> DatasetInfo:
    """dataset.json: CMU alone as before; a mix names every source's licence, credit and share-alike terms."""
    summary = [licences[s].as_dict() for s in sources]
    if tuple(sources) == ("cmu",):
        return DatasetInfo(
            name="cmu", source="CMU Graphics Lab Motion Capture Database", caption_kind="curated",
            licence=CMU_LICENCE, commercial_use=True, acknowledgement=CMU_ACK, sources=summary,
            description="CMU mocap takes as SMPL-22 HumanML3D features; captions from HumanML3D, KIT-ML, CMU "
            "descriptions and the motion itself (origins in captions.tsv).",
        )  # fmt: skip
    share_alike = [licences[s].name for s in sources if licences[s].share_alike]
    licence = "; ".join(f"{licences[s].name}: {licences[s].licence}" for s in sources)
    if share_alike:
        licence += f". Share-alike ({', '.join(share_alike)}): keep the credits and the same licence on copies " \
                   "and adaptations"
    return DatasetInfo(
        name="_".join(sources), source="; ".join(licences[s].name for s in sources), caption_kind="curated",
        licence=licence, commercial_use=all(licences[s].commercial_use for s in sources),
        acknowledgement=" ".join(licences[s].attribution for s in sources), sources=summary,
        description="Mocap takes of " + ", ".join(licences[s].name for s in sources) + " as SMPL-22 HumanML3D "
        "features; captions from HumanML3D, KIT-ML, CMU descriptions, the HDM05/ACCAD action labels and the motion "
        "itself (origins in captions.tsv; each clip's source and licence in corpus_index.tsv).",
    )  # fmt: skip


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
        "--source", choices=("all", "cmu", *LABELLED_SOURCES, "bandai"), default="all",
        help="which corpus (default: %(default)s = CMU plus HDM05 and ACCAD where --data holds them, in one dataset); "
        "bandai is CC BY-NC 4.0 and is tagged non-commercial",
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
        sources = held_sources(args.data) if args.source == "all" else (args.source,)
        result = build_corpus(
            args.data, args.out, sources=sources, overwrite=args.overwrite, mirror=not args.no_mirror,
            limit=args.limit, takes_per_subject=args.takes_per_subject,
        )  # fmt: skip
    for line in result["failures"]:
        print(f"failed: {line}", file=sys.stderr)
    stats = result["statistics"]
    n_clips = sum(stats["clips_per_split"].values())
    print(f"wrote {args.out}: {n_clips} clips ({stats['clips_per_split']}), {len(result['failures'])} takes failed")
    for source, s in stats.get("per_source", {}).items():
        print(f"  {source}: {s['clips']} clips, {s['minutes_without_mirrors']} min (without mirrors), "
              f"{s['captions']} captions")
    return 0
