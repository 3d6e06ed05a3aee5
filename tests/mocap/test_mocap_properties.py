"""Property-based tests of the BVH and ASF/AMC parsers (hypothesis; bounded: a few seconds in CI).

Valid files written from random skeletons must read back exactly; any edit of a real file must
give either a result with finite values or a one-line MotionFormatError naming the file. The
longer run is ``python -m mdd_core.mocap.fuzz`` (README, "Mocap import").
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mdd_core.errors import MotionFormatError
from mdd_core.mocap.asf_amc import amc_world_positions, parse_amc_text, parse_asf_text
from mdd_core.mocap.bvh import POSITION_CHANNELS, ROTATION_CHANNELS, bvh_world_positions, parse_bvh_text
from mdd_core.mocap.convert import import_file
from mdd_core.mocap.fuzz import cut_frames

CMU = Path(__file__).resolve().parents[1] / "data" / "mocap" / "cmu"
BVH_SEED = cut_frames((CMU / "bvh_mb" / "02_03.bvh").read_text(), ".bvh", 4)
ASF_TEXT = (CMU / "02.asf").read_text()
AMC_SEED = cut_frames((CMU / "02_03.amc").read_text(), ".amc", 4)
SKELETON = parse_asf_text(ASF_TEXT, "02.asf")

# derandomize: the same examples on every run, so that CI is deterministic; no example database
_BOUNDED = dict(deadline=None, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow])
FAST = settings(max_examples=60, **_BOUNDED)
numbers = st.floats(-500, 500, allow_nan=False).map(lambda x: round(x, 4))
# text that a broken or hostile file may hold: digits of other scripts, huge and non-finite numbers, keywords
junk = st.one_of(
    st.text(st.characters(codec="utf-8"), max_size=12),
    st.sampled_from(["\u00b2", "\u0663", "1e308", "-1e308", "1e-320", "nan", "inf", "{", "}", "JOINT", "End Site",
                     "ROOT x", "CHANNELS", "OFFSET", "MOTION", "Frames: 2", "Frame Time: 100", "\n", "\r", "\t"]),
)  # fmt: skip


@st.composite
def skeletons(draw: st.DrawFn) -> tuple[list[int], list[list[float]], list[tuple[str, ...]], np.ndarray]:
    n = draw(st.integers(1, 10))
    parents = [-1] + [draw(st.integers(0, k - 1)) for k in range(1, n)]
    offsets = [[draw(numbers) for _ in range(3)] for _ in range(n)]
    channels = []
    for k in range(n):
        rot = tuple(draw(st.permutations(ROTATION_CHANNELS)))
        pos = POSITION_CHANNELS if k == 0 or draw(st.booleans()) else ()
        channels.append(pos + rot if draw(st.booleans()) else rot + pos)
    frames = draw(st.integers(1, 4))
    width = sum(len(c) for c in channels)
    motion = np.array([[draw(numbers) for _ in range(width)] for _ in range(frames)]).reshape(frames, width)
    return parents, offsets, channels, motion


def write_bvh(parents: list[int], offsets: list[list[float]], channels: list[tuple[str, ...]], motion) -> str:
    children: dict[int, list[int]] = {}
    for k, p in enumerate(parents):
        children.setdefault(p, []).append(k)
    lines = ["HIERARCHY"]

    def emit(k: int, depth: int) -> None:  # depth <= 10 here: recursion is fine in the test's writer
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if k == 0 else 'JOINT'} j{k}")
        lines.append(pad + "{")
        lines.append(f"{pad}  OFFSET {' '.join(map(str, offsets[k]))}")
        lines.append(f"{pad}  CHANNELS {len(channels[k])} {' '.join(channels[k])}")
        for c in children.get(k, []):
            emit(c, depth + 1)
        if not children.get(k):
            lines.extend([f"{pad}  End Site", pad + "  {", f"{pad}    OFFSET 0 1 0", pad + "  }"])
        lines.append(pad + "}")

    emit(0, 0)
    lines += ["MOTION", f"Frames: {len(motion)}", "Frame Time: 0.0333333"]
    lines += [" ".join(map(str, row)) for row in motion]
    return "\n".join(lines) + "\n"


def _depth_first(parents: list[int]) -> list[int]:
    children: dict[int, list[int]] = {}
    for k, p in enumerate(parents):
        children.setdefault(p, []).append(k)
    order, stack = [], [0]
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(children.get(k, [])))
    return order


@FAST
@given(skeletons())
def test_a_written_bvh_reads_back_exactly(skeleton) -> None:
    parents, offsets, channels, motion = skeleton
    data = parse_bvh_text(write_bvh(parents, offsets, channels, motion))
    joints = [n for n in data.names if not n.endswith("_end")]
    order = _depth_first(parents)
    assert joints == [f"j{k}" for k in order]
    index = {n: i for i, n in enumerate(data.names)}
    for k in order:
        i = index[f"j{k}"]
        assert data.channels[i] == channels[k]
        np.testing.assert_array_equal(data.offsets[i], offsets[k])
        p = data.parents[i]
        assert (data.names[p] if p >= 0 else None) == (f"j{parents[k]}" if parents[k] >= 0 else None)
    np.testing.assert_array_equal(data.motion, motion)  # rows are written as they are, in file order
    assert np.isfinite(bvh_world_positions(data)).all()


def _splice(data: st.DataObject, text: str) -> str:
    """``text`` with one to three random spans replaced by junk."""
    for _ in range(data.draw(st.integers(1, 3))):
        a = data.draw(st.integers(0, len(text)))
        b = data.draw(st.integers(a, min(len(text), a + 40)))
        text = text[:a] + data.draw(junk) + text[b:]
    return text


def _one_line(exc: MotionFormatError, name: str) -> None:
    message = str(exc)
    assert message.startswith(name) and "\n" not in message and "\r" not in message and len(message) < 500, message


@FAST
@given(st.data())
def test_any_edit_of_a_bvh_parses_to_finite_values_or_a_one_line_error(data: st.DataObject) -> None:
    text = _splice(data, BVH_SEED)
    try:
        parsed = parse_bvh_text(text, "edited.bvh")
    except MotionFormatError as exc:
        _one_line(exc, "edited.bvh")
        return
    assert np.isfinite(parsed.motion).all() and np.isfinite(parsed.offsets).all()
    assert parsed.motion.shape == (parsed.num_frames, parsed.num_channels)


@FAST
@given(st.data())
def test_any_edit_of_an_asf_or_amc_parses_to_finite_values_or_a_one_line_error(data: st.DataObject) -> None:
    edit_asf = data.draw(st.booleans())
    try:
        skeleton = parse_asf_text(_splice(data, ASF_TEXT), "edited.asf") if edit_asf else SKELETON
        motion = parse_amc_text(AMC_SEED if edit_asf else _splice(data, AMC_SEED), skeleton, "edited.amc")
    except MotionFormatError as exc:
        _one_line(exc, "edited.asf" if edit_asf else "edited.amc")
        return
    assert all(np.isfinite(v).all() for v in motion.values.values())
    assert motion.frame_numbers[0] >= 1 and (np.diff(motion.frame_numbers) == 1).all()
    amc_world_positions(skeleton, motion)  # may be huge for an edited length: import_file refuses those


@settings(max_examples=40, **_BOUNDED)
@given(st.data())
def test_the_whole_import_gives_finite_joints_or_a_one_line_error(data: st.DataObject) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "02_03.bvh"
        path.write_text(_splice(data, BVH_SEED), encoding="utf-8", errors="surrogatepass")
        try:
            result = import_file(path)
        except MotionFormatError as exc:
            _one_line(exc, str(path))
            return
        assert np.isfinite(result.joints).all()
        assert np.abs(result.joints).max() < 1e4
