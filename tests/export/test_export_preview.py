"""Stick-figure previews: sizes, determinism, speed, orientation and colours, errors."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from mdd_core.export import joint_rotations as jr
from mdd_core.export.preview import View, ffmpeg_executable, render_frames, save_filmstrip, save_preview

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures" / "humanml3d_repr"
BLUE, RED, DARK = (30, 110, 230), (225, 50, 40), (55, 55, 55)


def _clip(name: str = "01_walk_turn") -> np.ndarray:
    return np.load(FIXTURES / f"{name}.npz")["global_positions"]


def _t_pose() -> np.ndarray:
    rest = jr.fit_rest_pose(_clip())
    rest[:, 1] -= rest[:, 1].min()  # stand on the floor, facing +Z
    return rest[None]


def _pixels(image: Image.Image, rgb: tuple[int, int, int]) -> np.ndarray:
    a = np.asarray(image.convert("RGB")).astype(int)
    ys, xs = np.nonzero(np.abs(a - np.array(rgb)).sum(axis=-1) < 30)
    return np.stack([xs, ys], axis=1)


def test_gif_has_one_frame_per_pose_and_is_deterministic(tmp_path: Path) -> None:
    long, short = _clip("01_walk_turn")[:60], _clip("03_jump")[:25]
    a = save_preview(tmp_path / "a.gif", [long, short], ["a walk and a left turn", None], size=160)
    b = save_preview(tmp_path / "b.gif", [long, short], ["a walk and a left turn", None], size=160)
    assert a.read_bytes() == b.read_bytes()
    with Image.open(a) as gif:
        assert gif.n_frames == len(long)
        assert gif.size[0] == 2 * 160 and gif.size[1] > 160
        assert gif.info["duration"] == 50  # 20 fps
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif", "b.gif"]  # no temporary files


def test_196_frame_gif_is_fast(tmp_path: Path) -> None:
    clip = np.concatenate([_clip(), _clip()])[:196]
    start = time.perf_counter()
    save_preview(tmp_path / "long.gif", clip, "a person walks and turns left")
    assert time.perf_counter() - start < 5.0


def test_figure_is_upright_and_left_is_blue_on_the_viewers_right() -> None:
    """Seen from the front, a body facing +Z shows its left (blue) on the viewer's right."""
    frame = next(render_frames(_t_pose(), fps=20, size=200, view=View(azimuth_deg=0.0, elevation_deg=10.0), mode="RGB"))
    blue, red, dark = _pixels(frame, BLUE), _pixels(frame, RED), _pixels(frame, DARK)
    assert len(blue) > 50 and len(red) > 50 and len(dark) > 50
    assert blue[:, 0].mean() > dark[:, 0].mean() + 15 and red[:, 0].mean() < dark[:, 0].mean() - 15
    head_y = dark[:, 1].min()  # the head is the highest dark part
    feet_y = max(blue[:, 1].max(), red[:, 1].max())
    assert feet_y - head_y > 100  # upright: feet well below the head


def test_seen_from_behind_the_sides_swap() -> None:
    frame = next(render_frames(_t_pose(), size=200, view=View(azimuth_deg=180.0, elevation_deg=10.0), mode="RGB"))
    assert _pixels(frame, BLUE)[:, 0].mean() < _pixels(frame, RED)[:, 0].mean()


def test_camera_is_fixed_over_the_clip() -> None:
    """A moving camera would move the floor grid: no grid pixel of frame 0 turns into background later."""
    frames = [np.asarray(f.convert("RGB")).astype(int) for f in render_frames(_clip(), size=120)]
    grid = np.abs(frames[0] - np.array((212, 212, 212))).sum(-1) == 0
    assert grid.sum() > 200
    for f in frames[1:]:
        background = np.abs(f - np.array((250, 250, 250))).sum(-1) == 0
        assert not np.any(grid & background)


def test_filmstrip_size_and_determinism(tmp_path: Path) -> None:
    clips = [_clip("01_walk_turn"), _clip("04_sit_down")]
    a = save_filmstrip(tmp_path / "a.png", clips, ["walk", "sit down"], frames=6, cell=100)
    b = save_filmstrip(tmp_path / "b.png", clips, ["walk", "sit down"], frames=6, cell=100)
    assert a.read_bytes() == b.read_bytes()
    with Image.open(a) as png:
        assert png.size[0] == 600 and png.size[1] > 200
        assert len(_pixels(png, BLUE)) > 100 and len(_pixels(png, RED)) > 100


@pytest.mark.skipif(ffmpeg_executable() is None, reason="no ffmpeg (pip install imageio-ffmpeg)")
def test_mp4(tmp_path: Path) -> None:
    out = save_preview(tmp_path / "clip.mp4", _clip()[:30], "walk", size=96)
    data = out.read_bytes()
    assert data[4:8] == b"ftyp" and len(data) > 1000


def test_errors_name_the_argument(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"unsupported preview format '\.avi'"):
        save_preview(tmp_path / "x.avi", _clip())
    with pytest.raises(ValueError, match="captions: 1 given for 2 motions"):
        save_preview(tmp_path / "x.gif", [_clip(), _clip()], ["one"])
    with pytest.raises(ValueError, match=r"motions\[1\]: expected SMPL-22 joints"):
        save_preview(tmp_path / "x.gif", [_clip(), np.zeros((4, 21, 3))])
    with pytest.raises(ValueError, match="fps=-1"):
        save_preview(tmp_path / "x.gif", _clip(), fps=-1)
    with pytest.raises(ValueError, match="size=8: expected a whole number of pixels"):
        save_preview(tmp_path / "x.gif", _clip(), size=8)
    with pytest.raises(ValueError, match="a filmstrip is written as .png"):
        save_filmstrip(tmp_path / "x.jpg", _clip())
    assert list(tmp_path.iterdir()) == []
