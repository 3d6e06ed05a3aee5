"""HDM05 and ACCAD: two labelled mocap sets as windows for the corpus (``mdd corpus``).

* **HDM05** (``hdm05/``: ``amc/HDM_<actor>_<class>_<take>_120.amc[.xz]``, ``asf/HDM_<actor>.asf[.xz]``).
  Its "cut" clips are single repetitions, most shorter than the 2 s (40 frames) a HumanML3D item
  needs. Consecutive cuts of one actor and class that are consecutive pieces of one take (the last
  frame of cut k is the first frame of cut k+1, to 1e-6 m) are joined back into that take, at
  120 fps, before resampling; its windows are made of whole cuts, so a window's caption can say how
  many repetitions it holds ("hops on both legs three times"). Cuts that stay shorter than 40
  frames are counted, not used. Split unit: the actor.
* **ACCAD** (``accad/Male1_bvh/Male1_<code>_<Label>.bvh[.xz]``, 30 fps, the ``accad`` rig): one take
  per file, windowed like CMU's takes; the label captions a window when the label is ``steady`` or
  the window covers most of the take. One actor, so the split unit is the take.

Licences (shared/data/README.md, "HDM05 and ACCAD") are in :data:`SOURCE_LICENCES`; the corpus
writes them per clip into its index and as a summary into ``dataset.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdd_core.data.label_captions import accad_label, label_captions, label_text
from mdd_core.errors import MDDError, MotionFormatError
from mdd_core.mocap.convert import load_motion, resample, to_smpl22, window_bounds
from mdd_core.mocap.hdm05 import parse_hdm05_name
from mdd_core.mocap.textio import base_name

TARGET_FPS = 20.0
CONTIGUOUS_M = 1e-6  # a cut continues the previous one when their shared frame agrees to this (metres)
LABEL_MIN_COVERAGE = 0.6  # a non-steady label captions a window covering this share of its take


@dataclass(frozen=True)
class SourceLicence:
    """What one source allows and asks for (``dataset.json`` ``sources``; a model's ``training_data``)."""

    name: str
    licence: str
    commercial_use: bool
    share_alike: bool
    attribution: str
    note: str = ""
    tag: str = ""  # short form for corpus_index.tsv

    def as_dict(self) -> dict:
        return {"name": self.name, "licence": self.licence, "commercial_use": self.commercial_use,
                "share_alike": self.share_alike, "attribution": self.attribution, "note": self.note}  # fmt: skip


SOURCE_LICENCES: dict[str, SourceLicence] = {
    "cmu": SourceLicence(
        "CMU Graphics Lab Motion Capture Database",
        "free for research and for inclusion in commercial products; not to be resold as data, even converted",
        commercial_use=True, share_alike=False, tag="CMU (free, no resale)",
        attribution="The data used in this project was obtained from mocap.cs.cmu.edu. "
        "The database was created with funding from NSF EIA-0196217.",
    ),
    "hdm05": SourceLicence(
        "HDM05 motion capture database", "CC BY-SA 3.0 Unported", commercial_use=True, share_alike=True,
        tag="CC BY-SA 3.0",
        attribution="The data used in this project was obtained from HDM05. M. Mueller, T. Roeder, M. Clausen, "
        "B. Eberhardt, B. Krueger, A. Weber: Documentation Mocap Database HDM05, technical report CG-2007-2, "
        "Universitaet Bonn, 2007.",
        note="share-alike: copies and adaptations (this dataset, and models trained on it where they count as "
        "adaptations) keep this attribution and CC BY-SA 3.0 or a compatible licence",
    ),
    "accad": SourceLicence(
        "ACCAD Motion Capture Lab, 'Male1' set", "CC BY 3.0 Unported (known second-hand)",
        commercial_use=True, share_alike=False,
        tag="CC BY 3.0 (second-hand)",
        attribution="Motion capture data: ACCAD (Advanced Computing Center for the Arts and Design), "
        "The Ohio State University.",
        note="licence known second-hand (quoted by two third-party licence surveys; ACCAD's own page was not "
        "reachable): re-check before release",
    ),
}  # fmt: skip


@dataclass
class LabelledWindow:
    """One window of a labelled take, ready for the corpus writer."""

    clip_stem: str  # clip id without the window number
    take_id: str
    subject: str
    split_unit: str  # what splits are assigned by (HDM05: actor, ACCAD: take)
    source: str  # "hdm05" or "accad"
    form: str  # "amc" or "bvh"
    file: str  # the (first) source file's name
    native_fps: float
    start: int  # 20 fps frames of the take, end exclusive
    end: int
    joints: np.ndarray  # (end - start, 22, 3) metres, Y up, 20 fps
    label: str
    captions: list[str] = field(default_factory=list)  # label captions ("" origin: f"{source}_label")


@dataclass
class LabelledSet:
    source: str
    windows: list[LabelledWindow]
    takes_found: int  # files
    takes_imported: int  # files imported (HDM05: cuts, before joining)
    takes_joined: int  # takes after joining cuts (= takes_imported for ACCAD)
    too_short: int  # takes giving no window of at least min_len frames
    failures: list[str]


def _one_line(exc: Exception) -> str:
    return " ".join(str(exc).split())


# --- HDM05 -----------------------------------------------------------------------------------


def hdm05_files(root: Path) -> list[Path]:
    """HDM05 AMC files under ``root`` (the ``hdm05/`` folder), sorted."""
    return sorted(p for p in root.rglob("HDM_*.amc*") if p.name.endswith((".amc", ".amc.xz")))


def join_contiguous(cuts: list[tuple[int, np.ndarray]]) -> list[tuple[list[int], np.ndarray, list[int]]]:
    """Join consecutive cuts ``(take number, (T, 22, 3) joints)`` whose shared frame agrees.

    Returns ``(take numbers, joints, first frame of each cut)`` per joined take; the shared frame
    is kept once. Cuts must be sorted by take number."""
    out: list[tuple[list[int], np.ndarray, list[int]]] = []
    for number, joints in cuts:
        if out:
            numbers, prev, starts = out[-1]
            if number == numbers[-1] + 1 and np.abs(prev[-1] - joints[0]).max() <= CONTIGUOUS_M:
                out[-1] = (numbers + [number], np.concatenate([prev, joints[1:]]), starts + [len(prev) - 1])
                continue
        out.append(([number], joints, [0]))
    return out


def pack_cuts(starts: list[int], total: int, max_len: int, min_len: int) -> list[tuple[int, int, int]]:
    """Windows ``(start, end, cuts)`` of whole cuts (cut k spans ``starts[k]..starts[k+1]``), each at most
    ``max_len`` frames, filled greedily; a last window shorter than ``min_len`` joins the previous one when
    that fits, else is left out. A cut longer than ``max_len`` is left out (none in HDM05's cut set)."""
    edges = list(starts) + [total]
    windows: list[list[int]] = []  # [start, end, cuts]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        if b - a > max_len:
            continue
        if windows and windows[-1][1] == a and b - windows[-1][0] <= max_len:
            windows[-1][1], windows[-1][2] = b, windows[-1][2] + 1
        else:
            windows.append([a, b, 1])
    if len(windows) >= 2 and windows[-1][1] - windows[-1][0] < min_len:
        last, prev = windows[-1], windows[-2]
        if prev[1] == last[0] and last[1] - prev[0] <= max_len:
            prev[1], prev[2] = last[1], prev[2] + last[2]
            windows.pop()
    return [(a, b, n) for a, b, n in windows if b - a >= min_len]


def load_hdm05(root: Path, *, max_len: int = 196, min_len: int = 40) -> LabelledSet:
    """Every HDM05 cut under ``root``, joined where contiguous, as labelled 20 fps windows."""
    files = hdm05_files(root)
    groups: dict[tuple[str, str], list[tuple[int, np.ndarray, Path, float]]] = {}
    failures: list[str] = []
    for path in files:
        name = parse_hdm05_name(path)
        if name is None:
            failures.append(f"{path}: not an HDM05 clip name (HDM_<actor>_<class>_<take>_<fps>.amc)")
            continue
        if label_text("hdm05", name.label) is None:
            failures.append(f"{path}: HDM05 class {name.label!r} has no caption templates")
            continue
        try:
            motion = load_motion(path)
            joints = to_smpl22(motion)
        except (MDDError, ValueError, OSError) as exc:
            failures.append(_one_line(exc))
            continue
        groups.setdefault((name.actor, name.label), []).append((name.take, joints, path, motion.fps))
    windows: list[LabelledWindow] = []
    joined_count = too_short = 0
    for (actor, label), cuts in sorted(groups.items()):
        cuts.sort(key=lambda c: c[0])
        by_number = {c[0]: c for c in cuts}
        for numbers, joints, starts in join_contiguous([(n, j) for n, j, _, _ in cuts]):
            joined_count += 1
            fps = by_number[numbers[0]][3]
            step = fps / TARGET_FPS
            take20 = resample(joints, fps, TARGET_FPS).astype(np.float32)
            # the first 20 fps frame of each cut: frame k * step of the joined take is kept
            starts20 = [min(math.ceil(s / step - 1e-9), len(take20)) for s in starts]
            span = f"{numbers[0]:03d}" + (f"-{numbers[-1]:03d}" if len(numbers) > 1 else "")
            take_id = f"HDM_{actor}_{label}_{span}"
            packed = pack_cuts(starts20, len(take20), max_len, min_len)
            if not packed:
                too_short += 1
            for start, end, reps in packed:
                windows.append(LabelledWindow(
                    clip_stem=take_id, take_id=take_id, subject=actor, split_unit=actor, source="hdm05",
                    form="amc", file=by_number[numbers[0]][2].name, native_fps=fps, start=start, end=end,
                    joints=take20[start:end], label=label, captions=label_captions("hdm05", label, reps),
                ))  # fmt: skip
    imported = sum(len(c) for c in groups.values())
    return LabelledSet("hdm05", windows, len(files), imported, joined_count, too_short, failures)


# --- ACCAD -----------------------------------------------------------------------------------


def accad_files(root: Path) -> list[Path]:
    """ACCAD BVH takes under ``root`` (the ``accad/`` folder), sorted."""
    return sorted(p for p in root.rglob("Male*_*.bvh*") if p.name.endswith((".bvh", ".bvh.xz")))


def load_accad(root: Path, *, max_len: int = 196, min_len: int = 40) -> LabelledSet:
    """Every ACCAD take under ``root`` as labelled 20 fps windows (linear resampling from 30 fps)."""
    files = accad_files(root)
    windows: list[LabelledWindow] = []
    failures: list[str] = []
    imported = too_short = 0
    for path in files:
        stem = base_name(path)
        label = accad_label(stem)
        text = label_text("accad", label) if label else None
        if text is None:
            failures.append(f"{path}: ACCAD label {label or stem!r} has no caption templates")
            continue
        try:
            motion = load_motion(path)
            take20 = resample(to_smpl22(motion), motion.fps, TARGET_FPS).astype(np.float32)
        except (MDDError, ValueError, OSError) as exc:
            failures.append(_one_line(exc))
            continue
        imported += 1
        bounds = window_bounds(len(take20), max_len, min_len)
        if not bounds:
            too_short += 1
        for start, end in bounds:
            covers = (end - start) >= LABEL_MIN_COVERAGE * len(take20)
            windows.append(LabelledWindow(
                clip_stem=stem, take_id=stem, subject=stem.split("_")[0], split_unit=stem, source="accad",
                form="bvh", file=path.name, native_fps=motion.fps, start=start, end=end, joints=take20[start:end],
                label=label, captions=label_captions("accad", label) if (text.steady or covers) else [],
            ))  # fmt: skip
    return LabelledSet("accad", windows, len(files), imported, imported, too_short, failures)


def load_labelled_set(source: str, root: Path, **options) -> LabelledSet:
    """``hdm05`` or ``accad`` from its folder; raises MotionFormatError if the folder holds none of its files."""
    loader = {"hdm05": load_hdm05, "accad": load_accad}[source]
    result = loader(root, **options)
    if not result.takes_found:
        pattern = "HDM_<actor>_<class>_<take>_<fps>.amc" if source == "hdm05" else "Male1_<code>_<Label>.bvh"
        raise MotionFormatError(str(root), f"no {source} files ({pattern}, optionally .xz) found")
    return result
