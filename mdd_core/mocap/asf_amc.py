"""Acclaim ASF (skeleton) and AMC (motion) readers, and forward kinematics to world positions.

Conventions follow the Acclaim format as CMU uses it (see ``shared/data/README.md``):

* ASF ``direction`` vectors are in world coordinates of the rest pose, ``length`` in ASF
  units (``:units length 0.45`` means 1 unit = 1/0.45 inch), angles in degrees unless
  ``:units angle rad``.
* A bone's ``axis a b c XYZ`` gives its local frame ``C``; the rotation order string is
  applied left to right (X first), so ``C = Rz(c) @ Ry(b) @ Rx(a)``. Motion rotations use
  the same order. A bone's world rotation is ``R_parent @ C @ M @ C^-1`` and its end point
  is ``start + length * R @ direction``.
* AMC frames are numbered from 1 and consecutive; each frame lists every bone that has a ``dof``,
  values in ``dof`` order. ``:DEGREES`` (default) or ``:RADIANS``. A partial take (frames cut at
  the start, e.g. 120..482) keeps its original numbers: :attr:`AMCMotion.first_frame` says where
  it starts, so that clip ranges counted from the full take's frame 1 stay aligned.

Positions are produced per bone at its *start* (the joint it rotates about), named by the
bone, plus ``<bone>_end`` for bones without children; the root is ``root``. So ``lfemur`` is
the hip joint, ``ltibia`` the knee, like BVH joints named after the bone they move.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.euler import euler_to_matrix
from mdd_core.mocap.textio import read_text

_ROTATION_DOFS = ("rx", "ry", "rz")
_ROOT_ORDER_WORDS = ("TX", "TY", "TZ", "RX", "RY", "RZ")


@dataclass
class ASFBone:
    """One ``begin ... end`` block of an ASF file.

    Attributes:
        name: bone name.
        direction: (3,) unit direction of the bone in world coordinates, rest pose.
        length: bone length in ASF units.
        axis: (3,) angles (degrees) of the bone's local frame.
        axis_order: rotation order of ``axis`` (and of the motion), e.g. ``"XYZ"``.
        dof: degrees of freedom in AMC value order, e.g. ``("rx", "rz")``; empty if none.
        limits: (len(dof), 2) joint limits as written (not enforced).
    """

    name: str
    direction: np.ndarray
    length: float
    axis: np.ndarray
    axis_order: str
    dof: tuple[str, ...] = ()
    limits: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))


@dataclass
class ASFSkeleton:
    """An ASF skeleton.

    Attributes:
        path: the file it was read from.
        length_unit: the ``:units length`` value; metres = value / length_unit * 0.0254.
        angles_in_degrees: True unless ``:units angle rad``.
        root_order: AMC value order of the root, e.g. ``("TX", "TY", "TZ", "RX", "RY", "RZ")``.
        root_axis: rotation order of the root, e.g. ``"XYZ"``.
        root_position: (3,) rest position of the root (CMU: 0).
        root_orientation: (3,) rest orientation angles of the root (CMU: 0).
        bones: bones by name, in file order.
        children: bone name -> child bone names, from ``:hierarchy`` (``root`` included).
    """

    path: str
    length_unit: float
    angles_in_degrees: bool
    root_order: tuple[str, ...]
    root_axis: str
    root_position: np.ndarray
    root_orientation: np.ndarray
    bones: dict[str, ASFBone]
    children: dict[str, list[str]]

    @property
    def metres_per_unit(self) -> float:
        """CMU FAQ: metres = value * (1 / length_unit) * 2.54 / 100."""
        return 0.0254 / self.length_unit

    def bone_order(self) -> list[str]:
        """Bones in depth-first hierarchy order, parents before children (``root`` excluded)."""
        order: list[str] = []
        stack = list(reversed(self.children.get("root", [])))
        while stack:
            name = stack.pop()
            order.append(name)
            stack.extend(reversed(self.children.get(name, [])))
        return order

    def parent_of(self) -> dict[str, str]:
        return {child: parent for parent, kids in self.children.items() for child in kids}

    def point_names(self) -> list[str]:
        """Names of the points :func:`amc_world_positions` returns, in its order."""
        names = ["root"]
        for bone in self.bone_order():
            names.append(bone)
            if not self.children.get(bone):
                names.append(f"{bone}_end")
        return names


@dataclass
class AMCMotion:
    """AMC motion data.

    Attributes:
        path: the file it was read from.
        frame_numbers: (T,) frame numbers as written: consecutive, from 1 for a whole take, from a
            later number for a take cut at the start.
        values: bone name -> (T, len(dof)) values in ``dof`` order (root: ``root_order``),
            angles in degrees (converted if the file says ``:RADIANS``).
    """

    path: str
    frame_numbers: np.ndarray
    values: dict[str, np.ndarray]

    @property
    def num_frames(self) -> int:
        return int(self.frame_numbers.shape[0])

    @property
    def first_frame(self) -> int:
        """0-based index of the first frame in the whole take (AMC frame number - 1; 0 for a whole take)."""
        return int(self.frame_numbers[0]) - 1


_FRAME_NUMBER_RE = re.compile(r"[0-9]+")  # ASCII digits only: str.isdigit() accepts '²', which int() refuses


def _is_frame_number(words: list[str]) -> bool:
    return len(words) == 1 and _FRAME_NUMBER_RE.fullmatch(words[0].lstrip("-")) is not None


def _floats(path: str, words: list[str], count: int, what: str, line: int) -> np.ndarray:
    if len(words) != count:
        raise MotionFormatError(path, f"{what}: expected {count} numbers, found {len(words)}", line)
    try:
        values = np.array([float(w) for w in words], dtype=np.float64)
    except ValueError:
        raise MotionFormatError(path, f"{what}: {' '.join(words)!r} is not a list of numbers", line) from None
    if not np.isfinite(values).all():
        raise MotionFormatError(path, f"{what}: NaN or infinite value", line)
    return values


def read_asf(path: str | Path) -> ASFSkeleton:
    """Parse an ASF file (plain or ``.xz``).

    Raises:
        MotionFormatError: missing sections, malformed bone blocks, bones named in the
            hierarchy but not defined (or the reverse), unsupported dof; names file and line.
    """
    return parse_asf_text(read_text(path), str(path))


def parse_asf_text(text: str, path: str = "<string>") -> ASFSkeleton:
    """Parse ASF text; ``path`` is only used in error messages. See :func:`read_asf`."""
    lines = [(n, line.split()) for n, line in enumerate(text.splitlines(), start=1)]
    lines = [(n, w) for n, w in lines if w and not w[0].startswith("#")]
    length_unit, degrees = 1.0, True
    root: dict[str, tuple[int, list[str]]] = {}
    bones: dict[str, ASFBone] = {}
    children: dict[str, list[str]] = {}
    seen: set[str] = set()
    section = ""
    bone: dict[str, tuple[int, list[str]]] | None = None
    limits: list[tuple[int, list[str]]] = []
    hierarchy_open = False
    for n, words in lines:
        head = words[0]
        if head.startswith(":"):
            section = head
            seen.add(head)
            if bone is not None:
                raise MotionFormatError(path, f"section {head} starts inside an unfinished bone block", n)
            continue
        if section == ":units":
            if head == "length":
                length_unit = float(_floats(path, words[1:], 1, "units length", n)[0])
                if length_unit <= 0:
                    raise MotionFormatError(path, f"units length {length_unit} is not positive", n)
            elif head == "angle":
                degrees = not (len(words) > 1 and words[1].lower().startswith("rad"))
        elif section == ":root":
            root[head.lower()] = (n, words[1:])
        elif section == ":bonedata":
            if head == "begin":
                bone, limits = {}, []
            elif head == "end":
                if bone is None:
                    raise MotionFormatError(path, "'end' without 'begin' in :bonedata", n)
                b = _make_bone(path, bone, limits, n, degrees)
                if b.name in bones:
                    raise MotionFormatError(path, f"bone {b.name!r} defined twice", n)
                bones[b.name] = b
                bone = None
            elif bone is None:
                raise MotionFormatError(path, f"{head!r} outside a begin/end bone block", n)
            elif head == "limits" or head.startswith("("):
                limits.append((n, words[1:] if head == "limits" else words))
            else:
                bone[head] = (n, words[1:])
        elif section == ":hierarchy":
            if head == "begin":
                hierarchy_open = True
            elif head == "end":
                hierarchy_open = False
            elif hierarchy_open:
                for child in words[1:]:
                    if child in {c for kids in children.values() for c in kids}:
                        raise MotionFormatError(path, f"bone {child!r} has two parents in :hierarchy", n)
                    if child not in bones:
                        raise MotionFormatError(path, f"bone {child!r} in :hierarchy is not defined in :bonedata", n)
                    if head != "root" and head not in bones:
                        raise MotionFormatError(path, f"parent {head!r} in :hierarchy is not a defined bone", n)
                children.setdefault(head, []).extend(words[1:])
    last = lines[-1][0] if lines else 1
    if bone is not None:
        raise MotionFormatError(path, "truncated: bone block without 'end'", last)
    for needed in (":root", ":bonedata", ":hierarchy"):
        if needed not in seen:
            raise MotionFormatError(path, f"no {needed} section (not an ASF file, or truncated)", last)
    if hierarchy_open:
        raise MotionFormatError(path, "truncated: :hierarchy without 'end'", last)
    placed = {c for kids in children.values() for c in kids}
    orphans = [b for b in bones if b not in placed]
    if orphans:
        raise MotionFormatError(path, f"bones not attached in :hierarchy: {', '.join(orphans)}", last)
    order_line, order = root.get("order", (last, list(_ROOT_ORDER_WORDS)))
    order = [w.upper() for w in order]
    if sorted(order) != sorted(_ROOT_ORDER_WORDS):
        raise MotionFormatError(
            path, f"root order {' '.join(order)!r} is not a permutation of TX TY TZ RX RY RZ", order_line
        )
    axis_line, axis = root.get("axis", (last, ["XYZ"]))
    if len(axis) != 1 or sorted(axis[0].upper()) != ["X", "Y", "Z"]:
        raise MotionFormatError(path, f"root axis {' '.join(axis)!r} is not an order of X, Y, Z", axis_line)
    pos_line, pos = root.get("position", (last, ["0", "0", "0"]))
    ori_line, ori = root.get("orientation", (last, ["0", "0", "0"]))
    orientation = _floats(path, ori, 3, "root orientation", ori_line)
    return ASFSkeleton(
        path=path,
        length_unit=length_unit,
        angles_in_degrees=degrees,
        root_order=tuple(order),
        root_axis=axis[0].upper(),
        root_position=_floats(path, pos, 3, "root position", pos_line),
        root_orientation=orientation if degrees else np.rad2deg(orientation),
        bones=bones,
        children=children,
    )


def _make_bone(
    path: str, fields: dict[str, tuple[int, list[str]]], limits: list, end_line: int, degrees: bool
) -> ASFBone:
    if "name" not in fields or not fields["name"][1]:
        raise MotionFormatError(path, "bone block without a name", end_line)
    name = fields["name"][1][0]
    for key in ("direction", "length", "axis"):
        if key not in fields:
            raise MotionFormatError(path, f"bone {name!r} has no {key!r}", end_line)
    n, words = fields["direction"]
    direction = _floats(path, words, 3, f"direction of bone {name!r}", n)
    norm = float(np.linalg.norm(direction))
    if norm > 0:
        direction = direction / norm
    n, words = fields["length"]
    length = float(_floats(path, words, 1, f"length of bone {name!r}", n)[0])
    n, axis_words = fields["axis"]
    if len(axis_words) != 4 or sorted(axis_words[3].upper()) != ["X", "Y", "Z"]:
        raise MotionFormatError(path, f"axis of bone {name!r}: expected three angles and an order like XYZ", n)
    axis = _floats(path, axis_words[:3], 3, f"axis of bone {name!r}", n)
    dof: tuple[str, ...] = ()
    if "dof" in fields:
        n, words = fields["dof"]
        dof = tuple(w.lower() for w in words)
        for d in dof:
            if d not in _ROTATION_DOFS:
                raise MotionFormatError(path, f"bone {name!r}: dof {d!r} is not supported (only rx, ry, rz)", n)
        if len(set(dof)) != len(dof):
            raise MotionFormatError(path, f"bone {name!r}: repeated dof in {' '.join(dof)!r}", n)
    limit_values = " ".join(" ".join(w) for _, w in limits).replace("(", " ").replace(")", " ").split()
    limit_line = limits[0][0] if limits else end_line
    lim = _floats(path, limit_values, 2 * len(dof), f"limits of bone {name!r}", limit_line) if limits else None
    return ASFBone(
        name=name,
        direction=direction,
        length=length,
        axis=axis if degrees else np.rad2deg(axis),
        axis_order=axis_words[3].upper(),
        dof=dof,
        limits=lim.reshape(-1, 2) if lim is not None else np.zeros((0, 2)),
    )


def read_amc(path: str | Path, skeleton: ASFSkeleton) -> AMCMotion:
    """Parse an AMC file (plain or ``.xz``) against its skeleton.

    Raises:
        MotionFormatError: no frames, frames not numbered n, n+1, n+2, ... (n >= 1), a bone missing from a
            frame or given twice, a bone the skeleton lacks or that has no dof, a wrong number
            of values, NaN/inf; the message names the file and the line.
    """
    return parse_amc_text(read_text(path), skeleton, str(path))


def _dof_count(skeleton: ASFSkeleton, name: str) -> int | None:
    if name == "root":
        return len(skeleton.root_order)
    bone = skeleton.bones.get(name)
    return None if bone is None or not bone.dof else len(bone.dof)


def parse_amc_text(text: str, skeleton: ASFSkeleton, path: str = "<string>") -> AMCMotion:
    """Parse AMC text; ``path`` is only used in error messages. See :func:`read_amc`."""
    lines = text.splitlines()
    start, radians = _header_end(lines)
    body = [(i, line) for i, line in enumerate(lines[start:], start=start) if line and not line.isspace()]
    if not body:
        raise MotionFormatError(path, "no motion frames", max(len(lines), 1))
    motion = _parse_amc_fast(path, skeleton, body)
    if motion is None:
        motion = _parse_amc_slow(path, skeleton, body)
    numbers = motion.pop("__frames__")
    if radians:
        motion = {k: (np.rad2deg(v) if k != "root" else _root_to_degrees(skeleton, v)) for k, v in motion.items()}
    return AMCMotion(path=path, frame_numbers=numbers.astype(np.int64), values=motion)


def _header_end(lines: list[str]) -> tuple[int, bool]:
    """Index of the first frame line after comments and ``:KEYWORD`` lines, and whether ``:RADIANS`` was seen."""
    radians = False
    for index, line in enumerate(lines):
        s = line.strip()
        if s.startswith(":"):
            radians = radians or s.upper() == ":RADIANS"
        elif s and not s.startswith("#"):
            return index, radians
    return len(lines), radians


def _root_to_degrees(skeleton: ASFSkeleton, values: np.ndarray) -> np.ndarray:
    out = values.copy()
    for k, word in enumerate(skeleton.root_order):
        if word.startswith("R"):
            out[:, k] = np.rad2deg(values[:, k])
    return out


def _parse_amc_fast(path: str, skeleton: ASFSkeleton, body: list[tuple[int, str]]) -> dict | None:
    """Parse files whose every frame lists the same bones in the same order (all of CMU's).

    The whole body is split into tokens at once and laid out as (frames, tokens per frame);
    the frame numbers and every bone-name token must sit where the first frame's layout puts
    them. Returns None otherwise, so that the line-by-line parser can name the exact problem.
    """
    first = body[0][1].split()
    if len(first) != 1:
        return None
    layout: list[tuple[str, int]] = []
    for _, line in body[1:]:
        words = line.split()
        if _is_frame_number(words):
            break
        count = _dof_count(skeleton, words[0])
        if count is None or len(words) != 1 + count:
            return None
        layout.append((words[0], count))
    names = [name for name, _ in layout]
    needed = ["root"] + [b for b, bone in skeleton.bones.items() if bone.dof]
    if not layout or len(set(names)) != len(names) or set(needed) - set(names):
        return None
    width = 1 + sum(1 + count for _, count in layout)
    tokens = " ".join(line for _, line in body).split()
    if len(tokens) % width:
        return None
    table = np.array(tokens, dtype=object).reshape(-1, width)
    frames = table.shape[0]
    name_cols, value_cols, col = [], [], 1
    for _, count in layout:
        name_cols.append(col)
        value_cols.extend(range(col + 1, col + 1 + count))
        col += 1 + count
    if not (table[:, name_cols] == np.array(names, dtype=object)).all():
        return None
    try:
        numbers = table[:, 0].astype(np.float64)
        values = table[:, value_cols].astype(np.float64)
    except ValueError:
        return None
    if not (numbers[0] >= 1 and np.array_equal(numbers, np.arange(numbers[0], numbers[0] + frames))):
        return None
    if not np.isfinite(values).all():
        return None
    out: dict[str, np.ndarray] = {"__frames__": numbers}
    start = 0
    for name, count in layout:
        out[name] = values[:, start : start + count]
        start += count
    return out


def _parse_amc_slow(path: str, skeleton: ASFSkeleton, body: list[tuple[int, str]]) -> dict:
    """Line-by-line AMC parser; raises on the first problem with its line number."""
    frames: list[dict[str, np.ndarray]] = []
    numbers: list[int] = []
    for i, line in body:
        words = line.split()
        if _is_frame_number(words):
            number = int(words[0])
            if not numbers and number < 1:
                raise MotionFormatError(path, f"frame number {number}, expected 1 or more (AMC counts from 1)", i + 1)
            expected = numbers[-1] + 1 if numbers else number
            if number != expected:
                raise MotionFormatError(
                    path, f"frame number {number}, expected {expected} (AMC frames are consecutive)", i + 1
                )
            numbers.append(number)
            frames.append({})
            continue
        if not frames:
            raise MotionFormatError(path, f"bone line {words[0]!r} before the first frame number", i + 1)
        name = words[0]
        count = _dof_count(skeleton, name)
        if count is None:
            why = "is not in the skeleton" if name != "root" and name not in skeleton.bones else "has no dof"
            raise MotionFormatError(path, f"bone {name!r} {why} ({skeleton.path})", i + 1)
        if name in frames[-1]:
            raise MotionFormatError(path, f"bone {name!r} appears twice in frame {numbers[-1]}", i + 1)
        if len(words) - 1 != count:
            problem = f"bone {name!r} has {len(words) - 1} values, its dof needs {count}"
            if i == body[-1][0] and len(words) - 1 < count:
                problem = "truncated: " + problem
            raise MotionFormatError(path, problem, i + 1)
        values = _floats(path, words[1:], count, f"values of bone {name!r}", i + 1)
        frames[-1][name] = values
    needed = ["root"] + [b for b, bone in skeleton.bones.items() if bone.dof]
    line_of_frame = _frame_lines(body)
    for k, frame in enumerate(frames):
        missing = [b for b in needed if b not in frame]
        if missing:
            problem = f"frame {numbers[k]} lacks bone(s) {', '.join(missing)}"
            if k == len(frames) - 1:
                problem = "truncated: " + problem
            raise MotionFormatError(path, problem, line_of_frame[k])
    return {"__frames__": np.asarray(numbers, dtype=np.float64)} | {b: np.stack([f[b] for f in frames]) for b in needed}


def _frame_lines(body: list[tuple[int, str]]) -> list[int]:
    return [i + 1 for i, line in body if _is_frame_number(line.split())]


def amc_world_positions(skeleton: ASFSkeleton, motion: AMCMotion) -> np.ndarray:
    """World positions (T, P, 3) in ASF units of the points in ``skeleton.point_names()``.

    Vectorised over frames: one loop over bones, numpy over time.
    """
    frames = motion.num_frames
    root_values = motion.values["root"]
    order = skeleton.root_order
    translation = np.stack([root_values[:, order.index(w)] for w in ("TX", "TY", "TZ")], axis=1)
    angles = np.stack([root_values[:, order.index("R" + a)] for a in skeleton.root_axis], axis=1)
    c_root = euler_to_matrix(skeleton.root_orientation[None, ::-1], skeleton.root_axis[::-1])[0]
    root_rot = c_root @ euler_to_matrix(angles[:, ::-1], skeleton.root_axis[::-1]) @ c_root.T
    start = {"root": translation + skeleton.root_position}
    rot = {"root": root_rot}
    end = {"root": start["root"]}
    parent = skeleton.parent_of()
    points: list[np.ndarray] = [start["root"]]
    for name in skeleton.bone_order():
        bone = skeleton.bones[name]
        p = parent[name]
        c = euler_to_matrix(bone.axis[None, ::-1], bone.axis_order[::-1])[0]
        if bone.dof:
            vals = motion.values[name]
            full = np.zeros((frames, 3))
            for k, d in enumerate(bone.dof):
                full[:, _ROTATION_DOFS.index(d)] = vals[:, k]
            axis_index = [_ROTATION_DOFS.index("r" + a.lower()) for a in bone.axis_order]
            local = euler_to_matrix(full[:, axis_index][:, ::-1], bone.axis_order[::-1])
            rot[name] = rot[p] @ (c @ local @ c.T)
        else:
            rot[name] = rot[p]
        start[name] = end[p]
        end[name] = start[name] + bone.length * (rot[name] @ bone.direction)
        points.append(start[name])
        if not skeleton.children.get(name):
            points.append(end[name])
    return np.stack(points, axis=1)
