"""Which source joint is which SMPL joint: a preset, a user's mapping file, or the humanoid matcher.

Order (:func:`resolve_rig`): ``rig=`` names a preset (or ``auto`` for the matcher); else the
presets are tried by their joint names (:func:`mdd_core.mocap.rigs.detect_rig`), then the
matcher of :mod:`mdd_core.mocap.humanoid`. A mapping file then overrides single joints of the
result, or gives all 22 when nothing else maps the rig. Mapping files::

    # SMPL joint    source joint            (or: source_a  source_b  t  for a point between two)
    pelvis          Hips
    spine3          Chest3  Neck  0.5

or JSON ``{"pelvis": "Hips", "spine3": ["Chest3", "Neck", 0.5]}``, or the Blender add-on's saved bone map
(``{"format": "mdd-bone-map", "mapping": {...}}``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.humanoid import HumanoidMatch, match_humanoid
from mdd_core.mocap.rigs import PRESETS, Point, RigPreset, UnknownRigError, detect_rig, get_rig
from mdd_core.skeleton import SMPL22_JOINT_NAMES

BONE_MAP_FORMAT = "mdd-bone-map"  # {"format": ..., "mapping": {joint: bone}}, as the add-on saves it
FIX_HINT = "pass --rig PRESET or --mapping FILE (lines 'SMPL_joint source_joint')"


def read_mapping(path: str | Path) -> dict[str, Point]:
    """SMPL joint -> source point from a mapping file (text or ``.json``); errors name the file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MotionFormatError(str(path), f"cannot read the mapping file ({exc.__class__.__name__})") from None
    entries: list[tuple[int | None, str, list]] = []
    if path.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise MotionFormatError(str(path), f"not JSON: {exc.msg}", exc.lineno) from None
        if isinstance(data, dict) and data.get("format") == BONE_MAP_FORMAT:  # the Blender add-on's saved map
            data = data.get("mapping")
        if not isinstance(data, dict):
            raise MotionFormatError(str(path), "expected a JSON object {SMPL joint: source joint}")
        entries = [(None, str(k), v if isinstance(v, list) else [v]) for k, v in data.items()]
    else:
        for n, line in enumerate(text.splitlines(), start=1):
            words = line.split("#", 1)[0].split()
            if words:
                entries.append((n, words[0], words[1:]))
    out: dict[str, Point] = {}
    for line, joint, value in entries:
        if joint not in SMPL22_JOINT_NAMES:
            raise MotionFormatError(
                str(path), f"{joint[:40]!r} is not an SMPL joint ({', '.join(SMPL22_JOINT_NAMES)})", line
            )
        if len(value) == 1 and isinstance(value[0], str):
            out[joint] = Point(value[0])
        elif len(value) == 3 and all(isinstance(v, str) for v in value[:2]):
            try:
                t = float(value[2])
            except (TypeError, ValueError):
                raise MotionFormatError(str(path), f"{joint}: {str(value[2])[:40]!r} is not a fraction", line) from None
            if not 0.0 <= t <= 1.0:
                raise MotionFormatError(str(path), f"{joint}: fraction {t:g} is not within 0..1", line)
            out[joint] = Point(value[0], value[1], t)
        else:
            raise MotionFormatError(str(path), f"{joint}: expected one source joint, or two and a fraction", line)
    return out


def closest_preset(names: Sequence[str]) -> RigPreset:
    """The preset that maps the most SMPL joints of ``names`` (ties: the most required names present)."""

    def score(p: RigPreset) -> tuple[int, int]:
        have = {p.canonical(n) for n in names}
        return (22 - len(p.unmapped(names)), len(p.required() & have))

    return max(PRESETS.values(), key=score)


def _with_mapping(base: RigPreset | None, mapping: dict[str, Point], origin: str) -> RigPreset:
    joints = dict(base.joints) if base is not None else {}
    if base is not None and base.prefix:  # the base compares names without their prefix: so must the mapping
        canon = base.canonical
        mapping = {j: Point(canon(p.a), None if p.b is None else canon(p.b), p.t) for j, p in mapping.items()}
    joints.update(mapping)
    missing = [j for j in SMPL22_JOINT_NAMES if j not in joints]
    if missing:
        raise UnknownRigError(f"the mapping {origin} lacks SMPL joint(s) {', '.join(missing)} and no rig maps them")
    name = f"{base.name}+mapping" if base is not None else "mapping"
    if base is None:
        return RigPreset(name=name, description=f"mapping file {origin}", joints=joints)
    return dataclasses.replace(base, name=name, joints=joints, signature=())


def resolve_rig(
    names: Sequence[str],
    parents: Sequence[int],
    rest: np.ndarray,
    rig: str | RigPreset | None = None,
    mapping: str | Path | dict[str, Point] | None = None,
) -> tuple[RigPreset, str]:
    """The preset for a skeleton and how it was found (a line for the user).

    Raises:
        UnknownRigError: nothing maps it; the message names the closest preset, the SMPL
            joints it cannot map, what the name matcher missed, and the flags that fix it.
    """
    extra = mapping if isinstance(mapping, dict) or mapping is None else read_mapping(mapping)
    origin = "" if mapping is None or isinstance(mapping, dict) else str(mapping)
    base: RigPreset | None = None
    how = ""
    matched: HumanoidMatch | None = None
    matcher_problem = ""
    if rig is not None and rig != "auto":
        base = get_rig(rig)
        how = f"rig {base.name} (given)"
    else:
        if rig is None:
            try:
                base = detect_rig(names, source="joints")
                how = f"rig {base.name} (detected from the joint names)"
            except UnknownRigError:
                base = None
        if base is None:
            try:
                matched = match_humanoid(names, parents, rest)
                base = matched.preset
                how = "matched by joint names and hierarchy: " + matched.report_line()
            except UnknownRigError as exc:
                matcher_problem = str(exc)
    if extra:
        preset = _with_mapping(base, extra, origin or "given")
        how = (how + "; " if how else "") + f"{len(extra)} joint(s) from the mapping {origin or 'given'}"
    elif base is None:
        closest = closest_preset(names)
        missing = closest.unmapped(names)
        shown = ", ".join(list(names)[:4]) + (", ..." if len(names) > 4 else "")
        lacks = ", ".join(f"{j} (needs {' and '.join(closest.joints[j].names())})" for j in missing[:6])
        lacks += f" and {len(missing) - 6} more" if len(missing) > 6 else ""
        detail = f"cannot map SMPL joint(s) {lacks}" if missing else "lacks its signature joints"
        raise UnknownRigError(
            f"unknown rig (joints {shown}): {FIX_HINT}; the closest preset {closest.name!r} {detail}; "
            f"by names and hierarchy: {matcher_problem}"
        )
    else:
        preset = base
    unmapped = preset.unmapped(names)
    if unmapped:
        parts = [f"{j} (needs {' and '.join(preset.joints[j].names())})" for j in unmapped[:6]]
        more = f" and {len(unmapped) - 6} more" if len(unmapped) > 6 else ""
        raise UnknownRigError(f"rig {preset.name!r} cannot map SMPL joint(s) {', '.join(parts)}{more}: {FIX_HINT}")
    return preset, how
