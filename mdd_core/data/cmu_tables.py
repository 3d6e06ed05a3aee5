"""The side tables that come with the CMU data in ``../shared/data`` (see its README).

All are optional: a user's own full copy of the CMU database has none of them, and then
the corpus falls back to 120 fps (the rate of most CMU sessions) with a warning per trial,
no HumanML3D windows and no human captions.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path


def _read_tsv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


@dataclass(frozen=True)
class HumanML3DClip:
    """One HumanML3D clip cut from a CMU trial: a slice of the 20 fps array (end exclusive)."""

    humanml_id: str
    trial: str
    start: int
    end: int
    split: str


@dataclass
class CMUTables:
    fps: dict[str, float]
    descriptions: dict[str, str]
    clips: dict[str, list[HumanML3DClip]]  # trial -> clips
    humanml3d_captions: dict[str, list[tuple[str, float, float, float]]]  # id -> (text, start_s, end_s, dur_s)
    kitml_captions: dict[str, list[tuple[str, float, float]]]  # trial -> (text, start_s, end_s)

    @classmethod
    def load(cls, data_root: Path) -> CMUTables:
        """Read whatever tables exist under ``data_root`` (the folder holding cmu/, humanml3d_cmu/, kitml_cmu/)."""
        cmu = data_root / "cmu"
        fps: dict[str, float] = {}
        if (cmu / "fps.tsv").is_file():
            fps = {r["trial"]: float(r["fps"]) for r in _read_tsv(cmu / "fps.tsv") if r["fps"]}
        descriptions: dict[str, str] = {}
        if (cmu / "descriptions.tsv").is_file():
            descriptions = {r["trial"]: r["description"] for r in _read_tsv(cmu / "descriptions.tsv")}
        clips: dict[str, list[HumanML3DClip]] = {}
        h3d = data_root / "humanml3d_cmu"
        if (h3d / "clips.tsv").is_file():
            for r in _read_tsv(h3d / "clips.tsv"):
                if r["cmu_trial_alt_if_paired"]:  # two-person takes: which subject is ambiguous
                    continue
                clip = HumanML3DClip(
                    r["humanml_id"], r["cmu_trial"], int(r["start_frame_20fps"]), int(r["end_frame_20fps"]), r["split"]
                )
                clips.setdefault(clip.trial, []).append(clip)
        captions: dict[str, list[tuple[str, float, float, float]]] = {}
        if (h3d / "captions_partial.tsv").is_file():
            for r in _read_tsv(h3d / "captions_partial.tsv"):
                captions.setdefault(r["humanml_id"], []).append(
                    (r["caption"], float(r["start_s"]), float(r["end_s"]), float(r["clip_duration_s_textop"]))
                )
        kit: dict[str, list[tuple[str, float, float]]] = {}
        kit_path = data_root / "kitml_cmu" / "captions.tsv"
        if kit_path.is_file():
            for r in _read_tsv(kit_path):
                kit.setdefault(r["cmu_trial"], []).append((r["caption"], float(r["start_s"]), float(r["end_s"])))
        return cls(fps, descriptions, clips, captions, kit)
