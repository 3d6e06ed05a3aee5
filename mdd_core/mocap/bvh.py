"""BVH reader: any hierarchy, any channel order, then forward kinematics to world positions.

Parsing and kinematics are separate: :func:`read_bvh` gives a :class:`BVHData` (the file's
content, in file units), :func:`bvh_world_positions` turns it into joint positions.

Conventions (as in Blender's importer and the cgspeed/Bandai Namco files):

* Rotation channels compose in the order written: ``Zrotation Xrotation Yrotation`` is
  ``Rz @ Rx @ Ry`` acting on column vectors in the joint's frame; angles in degrees.
* A joint's translation relative to its parent is its ``OFFSET``; where the joint has
  position channels, their values *replace* the matching offset components (the Bandai
  Namco files repeat each OFFSET in its position channels; cgspeed roots have OFFSET 0).
* ``End Site`` blocks become channel-less joints named ``<parent>_end``.
* Line endings may be CRLF, LF, CR or mixed; indentation may be tabs or spaces; ``Frames:``
  may be followed by a tab.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.euler import euler_to_matrix
from mdd_core.mocap.textio import read_text

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(\S*)\s*$")
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S*)\s*$")
_COUNT_RE = re.compile(r"[0-9]+")  # ASCII digits: str.isdigit() accepts '²', which int() refuses


@dataclass
class BVHData:
    """The content of one BVH file, in the file's own units.

    Attributes:
        path: the file it was read from.
        names: joint names in file (depth-first) order; End Sites are ``<parent>_end``.
        parents: (J,) index of each joint's parent, -1 for a root; parents come first.
        offsets: (J, 3) ``OFFSET`` of each joint in its parent's frame.
        channels: per joint, the channel names in file order (empty for End Sites).
        is_end_site: (J,) True for End Site joints.
        frame_time: seconds per frame as the header says (``Frame Time``).
        motion: (T, C) channel values, one row per frame, columns in channel order.
    """

    path: str
    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    is_end_site: np.ndarray
    frame_time: float
    motion: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.motion.shape[0])

    @property
    def num_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def header_fps(self) -> float:
        """The frame rate the header claims, ``1 / Frame Time``, rounded to a whole number when within 0.01.

        Headers store few digits (``.0083333`` s is 120.0005 fps). CMU BVH headers say 120
        even for 60 fps takes; see :mod:`mdd_core.mocap.fps`.
        """
        rate = 1.0 / self.frame_time  # inf for a frame time of 1e-320: the caller checks the range
        if np.isfinite(rate) and round(rate) >= 1 and abs(rate - round(rate)) < 0.01:
            return float(round(rate))
        return rate

    @property
    def channel_starts(self) -> np.ndarray:
        """(J,) index of each joint's first column in :attr:`motion`."""
        counts = np.array([len(c) for c in self.channels], dtype=np.int64)
        return np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)


class _Tokens:
    """Whitespace tokens of the hierarchy part, each with its 1-based line number."""

    def __init__(self, path: str, lines: list[str], stop: int) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        for n, line in enumerate(lines[:stop], start=1):
            self.items.extend((tok, n) for tok in line.split())
        self.pos = 0
        self.last_line = stop

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise MotionFormatError(
                self.path, f"truncated: the HIERARCHY section ends early, expected {what}", self.last_line
            )
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def rest_of_line(self, line: int) -> list[str]:
        """The tokens left on ``line`` before a ``{`` (consumed)."""
        rest = []
        while self.pos < len(self.items) and self.items[self.pos][1] == line and self.items[self.pos][0] != "{":
            rest.append(self.items[self.pos][0])
            self.pos += 1
        return rest

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise MotionFormatError(self.path, f"expected {word!r}, found {tok!r}", line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError:
            raise MotionFormatError(self.path, f"{what}: {tok!r} is not a number", line) from None
        if not np.isfinite(value):
            raise MotionFormatError(self.path, f"{what}: {tok!r} is not finite", line)
        return value


def read_bvh(path: str | Path) -> BVHData:
    """Parse a BVH file (plain or ``.xz``) into a :class:`BVHData`.

    Raises:
        MotionFormatError: the file is truncated, lacks the MOTION section, names an
            unknown channel, has a frame row with the wrong number of values, holds NaN or
            infinite values, or has no frames. The message names the file and the line.
    """
    return parse_bvh_text(read_text(path), str(path))


def parse_bvh_text(text: str, path: str = "<string>") -> BVHData:
    """Parse BVH text; ``path`` is only used in error messages. See :func:`read_bvh`."""
    lines = text.splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    hierarchy_end = len(lines) if motion_line is None else motion_line
    tokens = _Tokens(path, lines, hierarchy_end)
    if not tokens.items:
        raise MotionFormatError(path, "empty file, not a BVH file", 1)
    tok, line = tokens.next("'HIERARCHY'")
    if tok != "HIERARCHY":
        raise MotionFormatError(path, f"not a BVH file: expected 'HIERARCHY', found {tok!r}", line)

    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[str, ...]] = []
    end_sites: list[bool] = []
    index_of: dict[str, int] = {}

    def open_joint(parent: int, is_end: bool) -> int:
        """Read a joint's name, ``{``, OFFSET and CHANNELS; return its index."""
        if is_end:
            name = f"{names[parent]}_end"
        else:
            name, name_line = tokens.next("a joint name")
            if name == "{":
                raise MotionFormatError(path, "joint without a name", name_line)
            name = " ".join([name, *tokens.rest_of_line(name_line)])  # 3ds Max: "Bip01 Pelvis"
            if name in index_of:
                raise MotionFormatError(path, f"joint name {name!r} appears twice", name_line)
        index = len(names)
        names.append(name)
        index_of[name] = index
        parents.append(parent)
        end_sites.append(is_end)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offsets.append([tokens.number(f"OFFSET of {name!r}") for _ in range(3)])
        channels.append(())
        if not is_end and tokens.peek() == "CHANNELS":
            tokens.next("'CHANNELS'")
            count_tok, count_line = tokens.next("a channel count")
            if not _COUNT_RE.fullmatch(count_tok) or int(count_tok) > 6:
                raise MotionFormatError(
                    path, f"channel count of {name!r}: {count_tok!r} is not a count of 0 to 6", count_line
                )
            chans = []
            for _ in range(int(count_tok)):
                chan, chan_line = tokens.next(f"a channel name of {name!r}")
                if chan not in POSITION_CHANNELS and chan not in ROTATION_CHANNELS:
                    raise MotionFormatError(path, f"unknown channel {chan!r} on joint {name!r}", chan_line)
                if chan in chans:
                    raise MotionFormatError(path, f"channel {chan!r} repeated on joint {name!r}", chan_line)
                chans.append(chan)
            channels[index] = tuple(chans)
        return index

    # Iterative, with an explicit stack of open joints: a hierarchy thousands of joints deep
    # must give a result or a MotionFormatError, never a RecursionError.
    while tokens.peek() is not None:
        tok, line = tokens.next("'ROOT'")
        if tok != "ROOT":
            raise MotionFormatError(path, f"expected 'ROOT', found {tok!r}", line)
        stack = [open_joint(-1, False)]
        while stack:
            current = stack[-1]
            name = names[current]
            tok, tok_line = tokens.next(f"'}}' closing joint {name!r}")
            if tok == "}":
                stack.pop()
            elif end_sites[current]:
                raise MotionFormatError(
                    path, f"expected '}}' closing the End Site of {names[parents[current]]!r}, found {tok!r}", tok_line
                )
            elif tok == "JOINT":
                stack.append(open_joint(current, False))
            elif tok == "End":
                tokens.expect("Site")
                stack.append(open_joint(current, True))
            else:
                raise MotionFormatError(
                    path, f"expected JOINT, End Site or '}}' in joint {name!r}, found {tok!r}", tok_line
                )
    if not names:
        raise MotionFormatError(path, "the HIERARCHY section has no ROOT joint", hierarchy_end)
    if motion_line is None:
        raise MotionFormatError(path, "no MOTION section (file truncated?)", len(lines))

    n_channels = sum(len(c) for c in channels)
    frames, frame_time, first_row = _parse_motion_header(path, lines, motion_line)
    motion = _parse_rows(path, lines, first_row, frames, n_channels)
    return BVHData(
        path=path,
        names=names,
        parents=np.asarray(parents, dtype=np.int64),
        offsets=np.asarray(offsets, dtype=np.float64).reshape(-1, 3),
        channels=channels,
        is_end_site=np.asarray(end_sites, dtype=bool),
        frame_time=frame_time,
        motion=motion,
    )


def _parse_motion_header(path: str, lines: list[str], motion_line: int) -> tuple[int, float, int]:
    """Read ``Frames:`` and ``Frame Time:`` after MOTION; return (frames, frame_time, index of first row)."""
    rest = [(i, lines[i]) for i in range(motion_line + 1, len(lines)) if lines[i].strip()]
    if len(rest) < 2:
        raise MotionFormatError(path, "truncated after MOTION: 'Frames:' and 'Frame Time:' lines missing", len(lines))
    (i_frames, frames_text), (i_time, time_text) = rest[0], rest[1]
    m = _FRAMES_RE.match(frames_text)
    if not m:
        raise MotionFormatError(path, f"expected 'Frames: N' after MOTION, found {frames_text.strip()!r}", i_frames + 1)
    if not _COUNT_RE.fullmatch(m.group(1)):
        raise MotionFormatError(path, f"frame count {m.group(1)!r} is not a whole number", i_frames + 1)
    frames = int(m.group(1))
    if frames == 0:
        raise MotionFormatError(path, "zero frames ('Frames: 0')", i_frames + 1)
    m = _FRAME_TIME_RE.match(time_text)
    if not m:
        raise MotionFormatError(path, f"expected 'Frame Time: seconds', found {time_text.strip()!r}", i_time + 1)
    try:
        frame_time = float(m.group(1))
    except ValueError:
        raise MotionFormatError(path, f"frame time {m.group(1)!r} is not a number", i_time + 1) from None
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionFormatError(path, f"frame time {m.group(1)!r} is not a positive number", i_time + 1)

    return frames, frame_time, i_time + 1


def _parse_rows(path: str, lines: list[str], first: int, frames: int, n_channels: int) -> np.ndarray:
    """Frame rows as a (frames, n_channels) array; every problem names its line."""
    row_lines = [i for i in range(first, len(lines)) if lines[i].strip()]
    if not row_lines:
        raise MotionFormatError(path, f"no frame rows (header declares {frames} frames)", len(lines))
    if n_channels == 0:
        raise MotionFormatError(path, "the hierarchy has no channels, so frame rows cannot be read", first + 1)
    try:
        motion = np.loadtxt([lines[i] for i in row_lines], dtype=np.float64, ndmin=2, comments=None)
        ok = motion.shape[1] == n_channels
    except ValueError:
        ok = False
    if not ok:  # find the first bad row to name its line
        for k, i in enumerate(row_lines):
            values = lines[i].split()
            if len(values) != n_channels:
                if k == len(row_lines) - 1 and len(values) < n_channels:
                    problem = f"truncated: last frame row has {len(values)} of {n_channels} values"
                else:
                    problem = f"frame row has {len(values)} values, the hierarchy has {n_channels} channels"
                raise MotionFormatError(path, problem, i + 1)
            for v in values:
                try:
                    float(v)
                except ValueError:
                    raise MotionFormatError(path, f"frame value {v!r} is not a number", i + 1) from None
        raise MotionFormatError(path, "frame rows could not be read", first + 1)
    bad = ~np.isfinite(motion)
    if bad.any():
        k = int(np.argwhere(bad)[0, 0])
        raise MotionFormatError(path, "frame row holds NaN or infinite values", row_lines[k] + 1)
    if motion.shape[0] < frames:
        raise MotionFormatError(
            path, f"truncated: header declares {frames} frames, file has {motion.shape[0]} rows", row_lines[-1] + 1
        )
    if motion.shape[0] > frames:
        raise MotionFormatError(
            path, f"header declares {frames} frames, file has {motion.shape[0]} rows", row_lines[frames] + 1
        )
    return motion


def bvh_local_transforms(data: BVHData, frames: slice | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint local rotations (T, J, 3, 3) and translations (T, J, 3) for ``frames`` (default: all)."""
    motion = data.motion if frames is None else data.motion[frames]
    count = motion.shape[0]
    n = len(data.names)
    rotations = np.broadcast_to(np.eye(3), (count, n, 3, 3)).copy()
    translations = np.broadcast_to(data.offsets, (count, n, 3)).copy()
    for j, (start, chans) in enumerate(zip(data.channel_starts, data.channels, strict=True)):
        rot_cols, order = [], ""
        for c, name in enumerate(chans):
            if name in POSITION_CHANNELS:
                translations[:, j, POSITION_CHANNELS.index(name)] = motion[:, start + c]
            else:
                rot_cols.append(start + c)
                order += name[0]
        if order:
            rotations[:, j] = euler_to_matrix(motion[:, rot_cols], order)
    return rotations, translations


_FK_CHUNK_POINT_FRAMES = 200_000  # about 40 MB of rotations per chunk, whatever the file's size


def bvh_world_positions(data: BVHData) -> np.ndarray:
    """World positions (T, J, 3) of every joint (End Sites included), in file units.

    Vectorised over frames: one loop over the joints, numpy over time, in chunks of frames so
    that memory stays bounded. Absurd values (an OFFSET of 1e308) give non-finite positions
    here, without a warning; :func:`mdd_core.mocap.convert.check_positions` refuses them.
    """
    frames, n = data.num_frames, len(data.names)
    world_pos = np.empty((frames, n, 3))
    step = max(1, _FK_CHUNK_POINT_FRAMES // max(n, 1))
    with np.errstate(over="ignore", invalid="ignore"):
        for first in range(0, frames, step):
            chunk = slice(first, min(first + step, frames))
            local_rot, local_t = bvh_local_transforms(data, chunk)
            world_rot = np.empty_like(local_rot)
            out = world_pos[chunk]
            for j in range(n):
                p = int(data.parents[j])
                if p < 0:
                    world_rot[:, j] = local_rot[:, j]
                    out[:, j] = local_t[:, j]
                else:
                    world_rot[:, j] = world_rot[:, p] @ local_rot[:, j]
                    out[:, j] = out[:, p] + np.einsum("tab,tb->ta", world_rot[:, p], local_t[:, j])
    return world_pos
