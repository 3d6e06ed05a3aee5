"""HDM05's file naming: which skeleton an AMC file uses, and its frame rate.

HDM05 (Mueller et al., Universitaet Bonn 2007) ships one Acclaim skeleton per actor,
``HDM_<actor>.asf`` (not one per file, not ``HDM.asf``), and names its cut clips
``HDM_<actor>_<class>_<take>_<fps>.amc``, e.g. ``HDM_bd_squat1Reps_003_120.amc``. The ASF
files are otherwise CMU-like (Vicon BodyLanguage, ``:units length 0.45``, degrees, Y up,
the same 31 bones), so the CMU reader and the ``cmu_asf`` rig preset read them unchanged.
Like CMU's, the AMC files carry no rate; the file name's last part does (120).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from mdd_core.mocap.textio import base_name

_NAME = re.compile(r"^HDM_(?P<actor>[A-Za-z]+)_(?P<label>[A-Za-z0-9]+)_(?P<take>\d+)_(?P<fps>\d+)$")
# Where the actor's skeleton may sit relative to the AMC: beside it, or in a sibling asf/ folder
# (the shared data keeps amc/ and asf/ apart).
_SKELETON_DIRS = (".", "../asf", "..")


@dataclass(frozen=True)
class HDM05Name:
    """The parts of an HDM05 clip name."""

    actor: str  # "bd", "bk", "dg", "mm", "tr"
    label: str  # the action class, e.g. "squat1Reps"
    take: int  # 1-based number of the cut within actor and class
    fps: float  # capture rate from the name (120)


def parse_hdm05_name(path: str | Path) -> HDM05Name | None:
    """``HDM_bd_squat1Reps_003_120.amc.xz`` -> HDM05Name('bd', 'squat1Reps', 3, 120.0); None if not HDM05."""
    m = _NAME.match(base_name(path))
    if not m:
        return None
    return HDM05Name(m["actor"], m["label"], int(m["take"]), float(m["fps"]))


def find_hdm05_asf(amc_path: str | Path) -> Path | None:
    """The actor's ``HDM_<actor>.asf`` (or ``.asf.xz``) for an HDM05 AMC file, None if not HDM05 or not found."""
    amc_path = Path(amc_path)
    name = parse_hdm05_name(amc_path)
    if name is None:
        return None
    for folder in _SKELETON_DIRS:
        for file in (f"HDM_{name.actor}.asf", f"HDM_{name.actor}.asf.xz", f"HDM_{name.actor}.ASF"):
            candidate = amc_path.parent / folder / file
            if candidate.is_file():
                return candidate.resolve()
    return None


def hdm05_fps(path: str | Path) -> float | None:
    """The frame rate an HDM05 file name states (``..._120.amc`` -> 120.0), or None."""
    name = parse_hdm05_name(path)
    return name.fps if name is not None and name.fps > 0 else None
