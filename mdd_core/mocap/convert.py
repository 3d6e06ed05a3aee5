"""From a mocap file to SMPL-22 joint positions in metres, Y up, at 20 fps, in windows.

The chain is ``load_motion`` (read, repair, forward kinematics, drop the T-pose frame,
units) -> ``to_smpl22`` (rig preset) -> ``resample`` (true fps -> 20 fps) ->
``split_windows`` (at most 196 frames, at least 40). ``import_file`` runs all of it;
``import_folder`` runs it over many files and collects failures instead of stopping.

Axes: every supported source is right-handed and Y-up with the subject's left at +X when
facing +Z, the convention of HumanML3D's processed joints (REFERENCE §1.1). HumanML3D got
there from AMASS (Z-up) with a Y/Z swap and then ``x *= -1`` (two reflections, i.e. a
rotation), so its non-'M' clips are not mirrored and neither are ours: positions are used
as the files give them. Facing and the start position are left to the feature code
(``move_to_origin`` is offered for previews).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.io import atomic_path
from mdd_core.mocap.asf_amc import ASFSkeleton, amc_world_positions, read_amc, read_asf
from mdd_core.mocap.axes import floor_offset, infer_up, normalise_axis, to_forward_z, to_y_up
from mdd_core.mocap.bvh import ROTATION_CHANNELS, BVHData, bvh_world_positions, read_bvh
from mdd_core.mocap.fps import resolve_fps, trial_id
from mdd_core.mocap.hdm05 import find_hdm05_asf, hdm05_fps, parse_hdm05_name
from mdd_core.mocap.mapping import resolve_rig
from mdd_core.mocap.rigs import RigPreset, UnknownRigError, get_rig
from mdd_core.mocap.textio import base_name, format_suffix
from mdd_core.skeleton import SMPL22_JOINT_NAMES

TARGET_FPS = 20.0
MAX_FRAMES = 196
MIN_FRAMES = 40
HEIGHT_RANGE_M = (1.4, 2.1)
# Stature / (ankle-to-head-joint chain length): HumanML3D's template (000021 frame 0) has a
# chain of 1.58 m (legs 0.93 m via hip and pelvis, trunk 0.65 m) for a body about 1.75 m tall.
STATURE_PER_CHAIN = 1.1
_UNIT_CANDIDATES_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
SOURCE_FPS_RANGE = (1.0, 10000.0)  # a frame time of 1e-320 s or 100 s is not motion capture
# Plausibility of the positions after forward kinematics, in metres and at the source rate; the
# shared CMU and Bandai Namco files stay far inside (benchmarks/mocap_plausibility.py, README).
MAX_COORDINATE_M = 10_000.0
MAX_FILE_COORDINATE = 1e12  # in file units, whatever they are (1e12 mm is a million km)
MAX_REACH_M = 2.5  # an SMPL-22 joint from the pelvis, any frame
MAX_PELVIS_SPEED_M_S = 30.0  # 99th percentile over the take
MAX_OUTPUT_FRAMES = 20 * 60 * 60 * 4  # four hours at 20 fps
MOTION_SUFFIXES = (".bvh", ".amc")


@dataclass
class SourceMotion:
    """A take as read from its file, before mapping to SMPL-22.

    Attributes:
        path: the source file.
        positions: (T, P, 3) world positions of the rig's points in metres, Y up; the
            added T-pose frame is already dropped.
        names: the P point names (BVH joints with End Sites as ``<parent>_end``; ASF
            bones at their start joint, ``root``, ``<leaf>_end``).
        fps: the true frame rate; ``fps_source`` says where it came from
            (``argument``, ``table``, ``header``, or ``file name`` for HDM05's AMC files).
        rig: the rig preset used.
        unit_m: metres per file unit; ``unit_source`` is ``asf``, ``preset`` or ``height``.
        dropped_tpose: whether frame 0 was removed as an added T-pose.
        first_frame: 0-based index of ``positions[0]`` in the whole take at ``fps`` (a partial
            AMC file numbered from 120 starts at 119; 0 otherwise).
        notes: what was found or inferred (rig and joint matches, up axis, units), one line each.
    """

    path: str
    positions: np.ndarray
    names: list[str]
    fps: float
    fps_source: str
    rig: RigPreset
    unit_m: float
    unit_source: str
    dropped_tpose: bool
    first_frame: int = 0
    notes: list[str] = dataclasses.field(default_factory=list)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])


def find_asf(amc_path: str | Path) -> Path:
    """The skeleton of an AMC file: CMU's ``SS.asf`` (or ``SS.asf.xz``) in the same folder, or
    HDM05's ``HDM_<actor>.asf`` beside it or in a sibling ``asf/`` folder (:mod:`mdd_core.mocap.hdm05`).

    Raises:
        MotionFormatError: no such file (e.g. CMU subject 35, whose ASF is not in the data).
    """
    amc_path = Path(amc_path)
    hdm05 = find_hdm05_asf(amc_path)
    if hdm05 is not None:
        return hdm05
    hdm_name = parse_hdm05_name(amc_path)
    if hdm_name is not None:
        raise MotionFormatError(
            str(amc_path), f"no skeleton: HDM_{hdm_name.actor}.asf (HDM05: one per actor) not next to it or in ../asf"
        )
    subject = base_name(amc_path).split("_")[0]
    for name in (f"{subject}.asf", f"{subject}.asf.xz", f"{subject}.ASF"):
        candidate = amc_path.parent / name
        if candidate.is_file():
            return candidate
    raise MotionFormatError(str(amc_path), f"no skeleton: {subject}.asf not found next to it")


def repair_offsets(data: BVHData, repairs: dict[str, str]) -> BVHData:
    """A copy of ``data`` where each joint in ``repairs`` with a zero OFFSET takes the OFFSET of the named joint."""
    if not repairs:
        return data
    offsets = data.offsets.copy()
    index = {n: i for i, n in enumerate(data.names)}
    for joint, source in repairs.items():
        if joint in index and source in index and not np.any(offsets[index[joint]]):
            offsets[index[joint]] = data.offsets[index[source]]
    return dataclasses.replace(data, offsets=offsets)


def load_motion(
    path: str | Path,
    *,
    fps: float | None = None,
    rig: str | RigPreset | None = None,
    fps_table: str | Path | dict[str, float] | None = None,
    skeleton: ASFSkeleton | str | Path | None = None,
    drop_tpose: bool | None = None,
    mapping: str | Path | dict | None = None,
    unit: str | float | None = None,
    up: str = "auto",
    forward: str | None = None,
) -> SourceMotion:
    """Read a BVH or AMC file (plain or ``.xz``) into metres, Y up, at its true frame rate.

    Args:
        path: ``*.bvh`` or ``*.amc``, optionally ``.xz``-compressed.
        fps: the true frame rate; overrides the table and the header.
        rig: a preset name or :class:`RigPreset`, or ``"auto"`` for the name-and-hierarchy
            matcher (:mod:`mdd_core.mocap.humanoid`); None = a preset detected from the joint
            names, else the matcher.
        fps_table: ``fps.tsv`` path or {trial: fps}; None = look for ``fps.tsv`` in the
            folders above the file (``shared/data/cmu/fps.tsv``).
        skeleton: the ASF for an AMC file (object or path); None = ``SS.asf`` next to it.
        drop_tpose: drop frame 0; None = when the rig preset says frame 0 is an added T-pose
            (CMU MotionBuilder and Daz BVH) *and* frame 0 is not continuous with the motion (the
            Xia 2015 files use CMU's names without the added frame).
        mapping: a mapping file or {SMPL joint: Point} overriding or completing the rig
            (:mod:`mdd_core.mocap.mapping`).
        unit: metres per file unit, or ``m``, ``cm``, ``mm``, ``inch``, ``ft``; None = the
            preset's or the ASF's, else inferred from the figure's height.
        up: the file's up axis (``y``, ``z``, ``-z``, ...) or ``auto`` to infer it from the motion.
        forward: the direction the subject faces in the file (``+z``, ``-z``, ``+x``, ``-x``),
            turned to +Z; None = left as it is.

    Raises:
        MotionFormatError: malformed file, unknown rig, implausible or unknown units, no frames.
    """
    path = Path(path)
    suffix = format_suffix(path)
    first_frame = 0
    notes: list[str] = []
    if suffix == ".bvh":
        data = read_bvh(path)
        preset, how = _preset(path, data.names, data.parents, bvh_rest_positions(data), rig, mapping)
        data = repair_offsets(data, preset.offset_repairs)
        raw = bvh_world_positions(data)
        rest_frame0: bool | None = frame0_is_rest_pose(data)
        names = list(data.names)
        header_fps: float | None = data.header_fps
        unit_m, unit_source = preset.unit_m, "preset"
    elif suffix == ".amc":
        if skeleton is None:
            skeleton = find_asf(path)
        if not isinstance(skeleton, ASFSkeleton):
            skeleton = read_asf(skeleton)
        amc = read_amc(path, skeleton)
        first_frame = amc.first_frame
        with np.errstate(over="ignore", invalid="ignore"):  # absurd lengths: refused by check_finite
            raw = amc_world_positions(skeleton, amc)
        names = skeleton.point_names()
        rest_frame0 = None
        preset, how = _preset(path, names, asf_point_parents(skeleton), raw[0], rig, mapping)
        header_fps = hdm05_fps(path)  # HDM05 names end in the rate (``_120``); CMU's AMC files state none
        unit_m, unit_source = skeleton.metres_per_unit, "asf"
    else:
        raise MotionFormatError(str(path), f"unsupported file type {suffix or '(none)'!r}; expected .bvh or .amc")
    notes.append(how)

    if drop_tpose is None:
        drop = preset.tpose_frame0 and (rest_frame0 if rest_frame0 is not None else True)
        if preset.tpose_frame0 and not drop:
            notes.append(f"frame 0 kept: rig {preset.name} usually adds a T-pose there, this file's frame 0 is motion")
    else:
        drop = drop_tpose
    if drop:
        if raw.shape[0] < 2:
            raise MotionFormatError(str(path), "no frames after the added T-pose frame 0")
        raw = raw[1:]
    try:
        rate, fps_source = resolve_fps(path, fps=fps, fps_table=fps_table, header_fps=header_fps)
    except ValueError as exc:
        raise MotionFormatError(str(path), str(exc).removeprefix(f"{path}: ")) from None
    if fps_source == "header" and suffix == ".amc":
        fps_source = "file name"  # an AMC has no header rate: HDM05's came from its name
    _check_rate(path, rate, fps_source, raw.shape[0])
    with np.errstate(invalid="ignore"):
        biggest = float(np.nan_to_num(np.abs(raw), nan=np.inf).max()) if raw.size else 0.0
    if biggest > MAX_FILE_COORDINATE:  # before any inference: 1e308 offsets overflow every measure
        raise MotionFormatError(
            str(path), f"joint positions reach {biggest:.3g} file units after forward kinematics (absurd OFFSET?)"
        )
    raw, up_note = _orient(path, raw, names, preset, up, forward)
    notes.append(up_note)
    if unit is not None:
        unit_m, unit_source = parse_unit(path, unit), "argument"
    if unit_m is None:
        unit_m, unit_source = _infer_unit(path, raw, names, preset), "height"
    else:
        _check_height(path, raw, names, preset, unit_m, unit_source)
    height = _height_units(raw, names, preset) * unit_m
    notes.append(f"units: {unit_m:g} m per unit ({unit_source}), figure {height:.2f} m tall")
    positions = raw * unit_m
    check_finite(path, positions)
    return SourceMotion(
        path=str(path),
        positions=positions,
        names=names,
        fps=rate,
        fps_source=fps_source,
        rig=preset,
        unit_m=unit_m,
        unit_source=unit_source,
        dropped_tpose=drop,
        first_frame=first_frame,
        notes=notes,
    )


UNIT_NAMES_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "in": 0.0254, "ft": 0.3048, "dm": 0.1}


def parse_unit(path: str | Path, unit: str | float) -> float:
    """Metres per file unit from ``--unit`` (a name or a positive number)."""
    if isinstance(unit, str) and unit.strip().lower() in UNIT_NAMES_M:
        return UNIT_NAMES_M[unit.strip().lower()]
    try:
        value = float(unit)
    except (TypeError, ValueError):
        value = float("nan")
    if not (np.isfinite(value) and value > 0):
        raise MotionFormatError(
            str(path), f"--unit {str(unit)[:40]!r}: expected {', '.join(UNIT_NAMES_M)} or metres per unit (> 0)"
        )
    return value


def bvh_rest_positions(data: BVHData) -> np.ndarray:
    """(J, 3) joint positions of the rest pose (OFFSETs only, no rotation), in file units."""
    rest = np.zeros((len(data.names), 3))
    with np.errstate(over="ignore", invalid="ignore"):
        for j, p in enumerate(data.parents):
            rest[j] = data.offsets[j] + (rest[p] if p >= 0 else 0.0)
    return rest


def asf_point_parents(skeleton: ASFSkeleton) -> list[int]:
    """Parent index of each point of ``skeleton.point_names()`` (a bone's point is its start joint)."""
    names = skeleton.point_names()
    index = {n: i for i, n in enumerate(names)}
    parent = skeleton.parent_of()
    out = []
    for name in names:
        if name == "root":
            out.append(-1)
        elif name.endswith("_end") and name not in skeleton.bones:
            out.append(index[name[: -len("_end")]])
        else:
            out.append(index[parent[name]])
    return out


def frame0_is_rest_pose(data: BVHData) -> bool:
    """Whether frame 0 looks like an added T-pose: the root's rotation channels are exactly 0 there.

    CMU's cgspeed conversions (MotionBuilder and Daz) add such a frame; files that reuse their
    joint names without it (the Xia 2015 style set) start with motion, and their frame 0 is kept.
    """
    roots = [j for j, p in enumerate(data.parents) if p < 0]
    start = data.channel_starts[roots[0]]
    rot = [start + c for c, name in enumerate(data.channels[roots[0]]) if name in ROTATION_CHANNELS]
    if data.num_frames < 2 or not rot:
        return data.num_frames >= 2
    return bool(np.all(data.motion[0, rot] == 0))


def _orient(
    path: Path, raw: np.ndarray, names: list[str], preset: RigPreset, up: str, forward: str | None
) -> tuple[np.ndarray, str]:
    """``raw`` turned Y-up (and to face +Z if ``forward`` is given), with a line saying what was done.

    A preset of one dataset's exporter knows its up axis (a take that crawls or lies throughout
    would mislead the inference); other rigs' up axis comes from the take's ankle-to-head direction."""
    try:
        if up == "auto" and preset.up_axis is not None:
            axis, note = preset.up_axis, f"up axis {preset.up_axis.lstrip('+')} (rig {preset.name}'s exporter)"
        elif up == "auto":
            axis, share = infer_up(preset.to_smpl22(raw, names))
            note = f"up axis {axis.lstrip('+')} (inferred from the ankle-to-head direction, {share:.0%} along it)"
            if share < 0.6:
                raise MotionFormatError(
                    str(path), f"up axis unclear: the figure is {share:.0%} along {axis} at best; pass --up"
                )
        else:
            axis, note = normalise_axis(up), f"up axis {up} (given)"
        out = to_y_up(raw, axis)
        if forward is not None:
            out = to_forward_z(out, forward)
            note += f", facing {forward} turned to +z"
    except ValueError as exc:
        if isinstance(exc, MotionFormatError):
            raise
        raise MotionFormatError(str(path), f"--up/--forward: {exc}") from None
    return out, note


def _check_rate(path: Path, rate: float, source: str, frames: int) -> None:
    """Refuse frame rates that are not motion capture, and takes that would become absurdly long."""
    lo, hi = SOURCE_FPS_RANGE
    if not lo <= rate <= hi:
        where = "the header's Frame Time gives" if source == "header" else f"the {source} says"
        raise MotionFormatError(str(path), f"{where} {rate:.3g} fps, outside {lo:g}-{hi:g} fps; pass --fps")
    out_frames = frames / rate * TARGET_FPS
    if out_frames > MAX_OUTPUT_FRAMES:
        raise MotionFormatError(
            str(path),
            f"{frames} frames at {rate:g} fps would be {out_frames:.0f} frames at {TARGET_FPS:g} fps "
            f"(more than {MAX_OUTPUT_FRAMES}, four hours)",
        )


def check_finite(path: str | Path, positions: np.ndarray) -> None:
    """Refuse positions (T, P, 3, metres) that are non-finite or far from anything (a root at 1e300)."""
    finite = np.isfinite(positions).all(axis=(1, 2))
    if not finite.all():
        frame = int(np.argmin(finite))
        raise MotionFormatError(
            str(path), f"non-finite joint positions after forward kinematics at frame {frame} (absurd OFFSET?)"
        )
    far = np.abs(positions).max(axis=(1, 2))
    if far.max() > MAX_COORDINATE_M:
        frame = int(np.argmax(far))
        raise MotionFormatError(str(path), f"a joint is {far[frame]:.3g} m from the origin at frame {frame}")


def check_body(path: str | Path, joints: np.ndarray, fps: float) -> None:
    """Refuse SMPL-22 joints (T, 22, 3, metres) that no body makes: stretched limbs, or a pelvis that flies.

    The speed test uses the 99th percentile of the pelvis speed, so that the odd glitch frame of
    real data (a CMU Daz take has one jump at 317 m/s) does not refuse a whole take.
    """
    reach = np.linalg.norm(joints - joints[:, :1], axis=2).max(axis=1)
    if reach.max() > MAX_REACH_M:
        frame = int(np.argmax(reach))
        raise MotionFormatError(
            str(path), f"a joint is {reach[frame]:.3g} m from the pelvis at frame {frame} (at most {MAX_REACH_M:g} m)"
        )
    if len(joints) > 1:
        speed = float(np.percentile(np.linalg.norm(np.diff(joints[:, 0], axis=0), axis=1) * fps, 99))
        if speed > MAX_PELVIS_SPEED_M_S:
            raise MotionFormatError(
                str(path), f"the pelvis moves at {speed:.3g} m/s or more in 1% of the frames "
                f"(at most {MAX_PELVIS_SPEED_M_S:g} m/s)",
            )  # fmt: skip


def _preset(
    path: Path,
    names: list[str],
    parents,
    rest: np.ndarray,
    rig: str | RigPreset | None,
    mapping: str | Path | dict | None = None,
) -> tuple[RigPreset, str]:
    try:
        return resolve_rig(names, parents, rest, rig, mapping)
    except (UnknownRigError, ValueError) as exc:
        if isinstance(exc, MotionFormatError):
            raise
        raise MotionFormatError(str(path), str(exc)) from None


def figure_height(joints: np.ndarray) -> float:
    """Estimated stature (in the joints' units) from one SMPL-22 frame (22, 3).

    Chain length ankle -> knee -> hip -> pelvis (mean of both legs) plus pelvis -> spine1 ->
    spine2 -> spine3 -> neck -> head, times ``STATURE_PER_CHAIN``. Pose-independent for rigid rigs.
    """
    j = SMPL22_JOINT_NAMES.index

    def chain(*names: str) -> float:
        idx = [j(n) for n in names]
        return float(sum(np.linalg.norm(joints[a] - joints[b]) for a, b in zip(idx[:-1], idx[1:], strict=True)))

    legs = 0.5 * (chain("L_ankle", "L_knee", "L_hip", "pelvis") + chain("R_ankle", "R_knee", "R_hip", "pelvis"))
    trunk = chain("pelvis", "spine1", "spine2", "spine3", "neck", "head")
    return (legs + trunk) * STATURE_PER_CHAIN


def _height_units(raw: np.ndarray, names: list[str], preset: RigPreset) -> float:
    return figure_height(preset.to_smpl22(raw[:1], names)[0])


def _check_height(path: Path, raw: np.ndarray, names: list[str], preset: RigPreset, unit_m: float, source: str) -> None:
    height = _height_units(raw, names, preset) * unit_m
    lo, hi = HEIGHT_RANGE_M
    if not lo <= height <= hi:
        raise MotionFormatError(
            str(path),
            f"unknown units: at {unit_m:g} m per unit ({source} {preset.name}) the figure would be {height:.2f} m "
            f"tall, a person is {lo}-{hi} m; pass --unit",
        )


def _infer_unit(path: Path, raw: np.ndarray, names: list[str], preset: RigPreset) -> float:
    height = _height_units(raw, names, preset)
    lo, hi = HEIGHT_RANGE_M
    for unit_m in _UNIT_CANDIDATES_M.values():
        if lo <= height * unit_m <= hi:
            return unit_m
    tried = ", ".join(f"{name} -> {height * u:.3g} m" for name, u in _UNIT_CANDIDATES_M.items())
    suggest = 1.75 / height if np.isfinite(height) and height > 0 else float("nan")
    raise MotionFormatError(
        str(path),
        f"unknown units: no unit gives a figure {lo}-{hi} m tall ({tried}); the figure is {height:.3g} units tall: "
        f"pass --unit METRES_PER_UNIT (--unit {suggest:.3g} makes it 1.75 m)",
    )


def to_smpl22(motion: SourceMotion, rig: str | RigPreset | None = None) -> np.ndarray:
    """(T, 22, 3) SMPL-22 joints in metres, Y up, at ``motion.fps`` (``rig`` overrides ``motion.rig``)."""
    preset = motion.rig if rig is None else get_rig(rig)
    try:
        return preset.to_smpl22(motion.positions, motion.names)
    except UnknownRigError as exc:
        raise MotionFormatError(motion.path, str(exc)) from None


def resample(
    joints: np.ndarray, src_fps: float, dst_fps: float = TARGET_FPS, mode: str = "auto", offset: float = 0.0
) -> np.ndarray:
    """Resample (T, ...) frames from ``src_fps`` to ``dst_fps``, starting ``offset`` source frames in.

    Modes:
        ``stride``: keep frames 0, s, 2s, ... with ``s = src_fps / dst_fps``, which must be a
            whole number (HumanML3D's ``down_sample = int(fps / 20)``: exact at 120 and 60 fps).
        ``linear``: sample times k / dst_fps, k = 0, 1, ... up to the last source frame,
            interpolating linearly between neighbouring frames (for e.g. 30 fps).
        ``auto``: ``stride`` when the ratio is a whole number, else ``linear``.
    """
    joints = np.asarray(joints)
    if not (src_fps > 0 and dst_fps > 0):
        raise ValueError(f"src_fps={src_fps!r}, dst_fps={dst_fps!r}: frame rates must be positive")
    ratio = src_fps / dst_fps
    whole = abs(ratio - round(ratio)) < 1e-6 and round(ratio) >= 1
    if mode == "auto":
        mode = "stride" if whole else "linear"
    if mode == "stride":
        if not whole:
            raise ValueError(f"mode='stride': {src_fps:g} fps is not a whole multiple of {dst_fps:g} fps; use 'linear'")
        if offset != round(offset):
            raise ValueError(f"mode='stride': offset {offset!r} is not a whole number of frames")
        return joints[int(round(offset)) :: int(round(ratio))].copy()
    if mode != "linear":
        raise ValueError(f"mode={mode!r}: expected 'auto', 'stride' or 'linear'")
    n = joints.shape[0]
    if n <= offset:
        return joints[:0].copy()
    count = int(math.floor((n - 1 - offset) / ratio + 1e-9)) + 1
    t = offset + np.arange(count) * ratio
    lo = np.minimum(np.floor(t).astype(np.int64), n - 1)
    hi = np.minimum(lo + 1, n - 1)
    w = (t - lo).reshape((-1,) + (1,) * (joints.ndim - 1))
    return joints[lo] * (1.0 - w) + joints[hi] * w


def grid_alignment(first_frame: int, src_fps: float, dst_fps: float = TARGET_FPS) -> tuple[float, int]:
    """Where a take that starts at source frame ``first_frame`` meets the ``dst_fps`` grid of the whole take.

    Returns (offset, start): the first kept sample is ``offset`` source frames into the file and
    is frame ``start`` of the whole take at ``dst_fps``. For a whole take both are 0; for an AMC
    file cut to frames 120..482 at 120 fps, (1.0, 20): frame 121 is the 20th sample of a stride of 6.
    """
    ratio = src_fps / dst_fps
    start = math.ceil(first_frame / ratio - 1e-9)
    return max(0.0, start * ratio - first_frame), start


def window_bounds(
    num_frames: int, max_len: int = MAX_FRAMES, min_len: int = MIN_FRAMES, placement: str = "even"
) -> list[tuple[int, int]]:
    """(start, end) frame ranges (end exclusive) cutting a take into windows.

    Placements:
        ``even`` (default): the fewest windows of at most ``max_len`` frames, consecutive,
            non-overlapping, covering the whole take, lengths differing by at most one
            (e.g. 200 frames -> 100 + 100). Loses no frames; a take shorter than ``min_len``
            gives none. With two or more windows each is longer than ``max_len / 2``.
        ``consecutive``: windows of exactly ``max_len`` from frame 0, the remainder kept if it
            has at least ``min_len`` frames.
    """
    if max_len < 1 or min_len < 1 or min_len > max_len:
        raise ValueError(f"max_len={max_len}, min_len={min_len}: need 1 <= min_len <= max_len")
    if num_frames < min_len:
        return []
    if placement == "even":
        count = -(-num_frames // max_len)
        edges = [round(k * num_frames / count) for k in range(count + 1)]
        return list(zip(edges[:-1], edges[1:], strict=True))
    if placement == "consecutive":
        bounds = [(s, min(s + max_len, num_frames)) for s in range(0, num_frames, max_len)]
        return [(s, e) for s, e in bounds if e - s >= min_len]
    raise ValueError(f"placement={placement!r}: expected 'even' or 'consecutive'")


def split_windows(
    joints: np.ndarray, max_len: int = MAX_FRAMES, min_len: int = MIN_FRAMES, placement: str = "even"
) -> list[np.ndarray]:
    """Cut (T, ...) frames into windows; see :func:`window_bounds`."""
    return [joints[s:e] for s, e in window_bounds(len(joints), max_len, min_len, placement)]


def move_to_origin(joints: np.ndarray) -> np.ndarray:
    """A copy of (T, 22, 3) joints moved so that frame 0's pelvis is at x = z = 0 (height kept)."""
    out = np.array(joints, dtype=np.float64, copy=True)
    out[..., 0] -= out[0, 0, 0]
    out[..., 2] -= out[0, 0, 2]
    return out


@dataclass
class ImportedMotion:
    """One imported take.

    Attributes:
        path: the source file.
        trial: CMU trial id from the file name, or the file's base name.
        joints: (T, 22, 3) SMPL-22 joints of the whole take at 20 fps, metres, Y up.
        windows: (start, end) ranges of ``joints`` (end exclusive), see :func:`window_bounds`.
        source_fps, fps_source, rig, unit_source: as in :class:`SourceMotion`.
        start_frame: the 20 fps frame of the whole take that ``joints[0]`` is (non-zero for a
            partial AMC take), so that clip ranges of the whole take can be placed on ``joints``.
        notes: what was found or inferred (rig and matches, up axis, units, floor), one line each.
    """

    path: str
    trial: str
    joints: np.ndarray
    windows: list[tuple[int, int]]
    source_fps: float
    fps_source: str
    rig: str
    unit_source: str
    start_frame: int = 0
    notes: list[str] = dataclasses.field(default_factory=list)

    def window_joints(self) -> list[np.ndarray]:
        return [self.joints[s:e] for s, e in self.windows]


def import_file(
    path: str | Path,
    *,
    fps: float | None = None,
    rig: str | RigPreset | None = None,
    fps_table: str | Path | dict[str, float] | None = None,
    mode: str = "auto",
    max_len: int = MAX_FRAMES,
    min_len: int = MIN_FRAMES,
    placement: str = "even",
    mapping: str | Path | dict | None = None,
    unit: str | float | None = None,
    up: str = "auto",
    forward: str | None = None,
    tpose_frame: bool | None = None,
    floor: bool = False,
) -> ImportedMotion:
    """Load, map to SMPL-22, resample to 20 fps and window one file. Raises ``MotionFormatError``.

    ``rig``, ``mapping``, ``unit``, ``up``, ``forward`` and ``tpose_frame`` (``drop_tpose``) are
    as in :func:`load_motion`; ``floor`` puts the lowest foot joint of the take at y = 0.
    """
    motion = load_motion(
        path, fps=fps, rig=rig, fps_table=fps_table, drop_tpose=tpose_frame, mapping=mapping, unit=unit, up=up,
        forward=forward,
    )  # fmt: skip
    offset, start_frame = grid_alignment(motion.first_frame, motion.fps, TARGET_FPS)
    smpl = to_smpl22(motion)
    check_body(path, smpl, motion.fps)
    joints = resample(smpl, motion.fps, TARGET_FPS, mode, offset)
    notes = list(motion.notes)
    if floor and len(joints):
        lift = floor_offset(joints)
        joints[..., 1] -= lift
        notes.append(f"floor: moved {-lift:+.3f} m so that the lowest foot joint is at 0")
    return ImportedMotion(
        path=motion.path,
        trial=trial_id(path) or base_name(path),
        joints=joints.astype(np.float32),
        windows=window_bounds(len(joints), max_len, min_len, placement),
        source_fps=motion.fps,
        fps_source=motion.fps_source,
        rig=motion.rig.name,
        unit_source=motion.unit_source,
        start_frame=start_frame,
        notes=notes,
    )


def is_motion_file(path: str | Path) -> bool:
    """True for ``*.bvh``, ``*.amc`` and their ``.xz`` forms."""
    return format_suffix(path) in MOTION_SUFFIXES


def expand_paths(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """Motion files among ``paths``; folders are searched recursively; sorted."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            found.extend(q for q in p.rglob("*") if q.is_file() and is_motion_file(q))
        else:
            found.append(p)
    return sorted(found)


def import_folder(
    paths: str | Path | Iterable[str | Path],
    *,
    out_dir: str | Path | None = None,
    fps_table: str | Path | dict[str, float] | None = None,
    rig: str | RigPreset | None = None,
    **options,
) -> tuple[list[ImportedMotion], list[str]]:
    """Import many files, going on past failures.

    Args:
        paths: files and/or folders (searched recursively for .bvh/.amc, plain or .xz).
        out_dir: if given, each window of each imported file is written there as
            ``<trial>_<k>.npy`` (float32 (T, 22, 3)), each through a temporary file and a rename;
            nothing is written for a file that fails.
        fps_table, rig, options: passed to :func:`import_file`.

    Returns:
        (results, failures): the imported takes, and one line ``"<path>: <problem>"`` per failed file.
    """
    results: list[ImportedMotion] = []
    failures: list[str] = []
    for path in expand_paths(paths):
        try:
            result = import_file(path, fps_table=fps_table, rig=rig, **options)
        except (MotionFormatError, OSError) as exc:
            failures.append(_one_line(path, exc))
            continue
        except Exception as exc:  # a bug must not stop a folder import: reported with its type, file skipped
            failures.append(_one_line(path, exc))
            continue
        results.append(result)
        if out_dir is not None:
            for k, window in enumerate(result.window_joints()):
                _save_npy(Path(out_dir) / f"{result.trial}_{k}.npy", window)
    return results, failures


def _one_line(path: Path, exc: Exception, limit: int = 400) -> str:
    text = str(exc) if isinstance(exc, MotionFormatError) else f"{path}: {exc.__class__.__name__}: {exc}"
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _save_npy(target: Path, array: np.ndarray) -> None:
    with atomic_path(target) as tmp, open(tmp, "wb") as fh:
        np.save(fh, array)
