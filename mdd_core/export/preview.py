"""Stick-figure previews of SMPL-22 motions: animated GIF/MP4 and a PNG filmstrip.

Plain numpy and Pillow (``ImageDraw``), no matplotlib. One or several motions are drawn
side by side, each in its own panel with its caption as the title, a floor grid (0.5 m
squares at y = 0), the pelvis trajectory on the floor (faint ahead, dark behind) and the
bones' shadows. Left-side bones are blue, right-side red, the spine and head dark grey.

The camera is orthographic, looking down ``elevation_deg`` from ``azimuth_deg`` around
the vertical axis (0 = in front of a body facing +Z, positive = toward the body's left,
i.e. the viewer's right). In an animation it is fixed and frames the whole clip; all
panels share one scale so that sizes compare. In a filmstrip each cell follows the pelvis
(the grid moves under the body) at a scale fixed over the strip.

Output is deterministic: the same motions give the same bytes (GIF, PNG). MP4 needs an
``ffmpeg`` executable: the one of the ``imageio-ffmpeg`` package or one on ``PATH``.
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from mdd_core.io import atomic_path
from mdd_core.skeleton import T2M, T2M_LEFT_JOINTS, T2M_RIGHT_JOINTS

GRID_STEP_M = 0.5
HEAD_JOINT = 15
ROOT = 0

# Palette (index, RGB); GIF frames are drawn directly in these indices.
_PALETTE = {
    "background": (250, 250, 250),
    "grid": (212, 212, 212),
    "shadow": (188, 188, 188),
    "trail_ahead": (206, 206, 236),
    "trail_behind": (70, 70, 170),
    "left": (30, 110, 230),
    "right": (225, 50, 40),
    "centre": (55, 55, 55),
    "text": (20, 20, 20),
}
_INDEX = {name: i for i, name in enumerate(_PALETTE)}
_SIDE = np.full(T2M.num_joints, "centre", dtype=object)
_SIDE[list(T2M_LEFT_JOINTS)] = "left"
_SIDE[list(T2M_RIGHT_JOINTS)] = "right"
_PARENTS = T2M.parents
_BONES = np.array([(int(_PARENTS[c]), c) for c in range(1, T2M.num_joints)])


@dataclass(frozen=True)
class View:
    """Camera direction: degrees around the vertical axis and above the horizon."""

    azimuth_deg: float = 35.0
    elevation_deg: float = 20.0

    def basis(self) -> np.ndarray:
        """Rows: screen right, screen up, toward the camera (unit vectors, world Y up)."""
        az, el = np.deg2rad(self.azimuth_deg), np.deg2rad(self.elevation_deg)
        toward = np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        right = np.cross([0.0, 1.0, 0.0], toward)
        right /= np.linalg.norm(right)
        return np.stack([right, np.cross(toward, right), toward])


# --------------------------------------------------------------------------------------
# Inputs


def _as_motions(motions: Any) -> list[np.ndarray]:
    items = [motions] if isinstance(motions, np.ndarray) and motions.ndim == 3 else list(motions)
    if not items:
        raise ValueError("motions: expected at least one (T, 22, 3) array")
    out = []
    for i, m in enumerate(items):
        a = np.asarray(m, dtype=np.float64)
        if a.ndim != 3 or a.shape[1:] != (T2M.num_joints, 3) or a.shape[0] < 1:
            raise ValueError(f"motions[{i}]: expected SMPL-22 joints of shape (T, 22, 3), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"motions[{i}]: contains NaN or infinite values")
        out.append(a)
    return out


def _as_captions(captions: Any, n: int) -> list[str]:
    if captions is None:
        return [""] * n
    items = [captions] if isinstance(captions, str) else list(captions)
    if len(items) != n:
        raise ValueError(f"captions: {len(items)} given for {n} motions")
    return ["" if c is None else str(c) for c in items]


def _check_pixels(value: int, name: str, least: int = 32) -> int:
    if not (isinstance(value, int) and value >= least):
        raise ValueError(f"{name}={value!r}: expected a whole number of pixels, at least {least}")
    return value


def _check_fps(fps: float) -> float:
    if not (isinstance(fps, int | float) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps={fps!r}: expected a positive frame rate")
    return float(fps)


# --------------------------------------------------------------------------------------
# Drawing


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _font_px(font: Any) -> int:
    """Nominal pixel height of a font (the bitmap fallback font has no ``size``)."""
    return int(getattr(font, "size", 11))


def _wrap(draw: ImageDraw.ImageDraw, text: str, font: Any, width: float, max_lines: int = 3) -> list[str]:
    lines: list[str] = []
    for word in text.split():
        if lines and draw.textlength(lines[-1] + " " + word, font=font) <= width:
            lines[-1] += " " + word
        else:
            lines.append(word)
    if len(lines) > max_lines:
        lines = lines[:max_lines]
        lines[-1] = lines[-1].rstrip(".") + "…"
    return lines


class _Painter:
    """Draws in palette indices (``P`` images) or RGB, at a supersampling factor."""

    def __init__(self, image: Image.Image, scale: float = 1.0) -> None:
        self.draw = ImageDraw.Draw(image)
        self.rgb = image.mode == "RGB"
        self.k = scale

    def ink(self, name: str) -> Any:
        return _PALETTE[name] if self.rgb else _INDEX[name]

    def lines(self, segments: np.ndarray, name: str, width: float) -> None:
        w = max(1, int(round(width * self.k)))
        ink = self.ink(name)
        for (x0, y0), (x1, y1) in segments * self.k:
            self.draw.line((x0, y0, x1, y1), fill=ink, width=w)

    def polyline(self, points: np.ndarray, name: str, width: float) -> None:
        if len(points) >= 2:
            self.draw.line(
                [tuple(p) for p in points * self.k], fill=self.ink(name), width=max(1, round(width * self.k))
            )

    def dots(self, points: np.ndarray, names: Sequence[str], radius: float) -> None:
        r = radius * self.k
        for (x, y), name in zip(points * self.k, names, strict=True):
            self.draw.ellipse((x - r, y - r, x + r, y + r), fill=self.ink(name))

    def text(self, xy: tuple[float, float], text: str, font: Any, name: str = "text") -> None:
        self.draw.text((xy[0] * self.k, xy[1] * self.k), text, fill=self.ink(name), font=font)


@dataclass
class _Camera:
    basis: np.ndarray  # (3, 3) rows: right, up, toward the camera
    centre: np.ndarray  # (2,) screen-plane coordinates (metres) shown at the panel centre
    scale: float  # pixels per metre
    origin: tuple[float, float]  # panel centre in pixels

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = points @ self.basis.T
        x = self.origin[0] + (q[..., 0] - self.centre[0]) * self.scale
        y = self.origin[1] - (q[..., 1] - self.centre[1]) * self.scale
        return np.stack([x, y], axis=-1), q[..., 2]


def _floor_segments(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Grid lines (N, 2, 3) at y = 0 covering the XZ box [lo, hi], on multiples of GRID_STEP_M."""
    lo = np.floor(lo / GRID_STEP_M - 1) * GRID_STEP_M
    hi = np.ceil(hi / GRID_STEP_M + 1) * GRID_STEP_M
    xs = np.arange(lo[0], hi[0] + 1e-9, GRID_STEP_M)
    zs = np.arange(lo[1], hi[1] + 1e-9, GRID_STEP_M)
    along_z = [[(x, 0.0, lo[1]), (x, 0.0, hi[1])] for x in xs]
    along_x = [[(lo[0], 0.0, z), (hi[0], 0.0, z)] for z in zs]
    return np.array(along_z + along_x, dtype=np.float64)


def _draw_body(painter: _Painter, cam: _Camera, pose: np.ndarray, width: float) -> None:
    """Shadow on the floor, then bones far to near, then joints and the head."""
    shadow = pose.copy()
    shadow[:, 1] = 0.0
    s_xy, _ = cam.project(shadow)
    painter.lines(s_xy[_BONES], "shadow", width)
    xy, depth = cam.project(pose)
    order = np.argsort(depth[_BONES].mean(axis=1), kind="stable")
    for b in order:
        parent, child = _BONES[b]
        painter.lines(xy[None, [parent, child]], _SIDE[child], width)
    painter.dots(xy, list(_SIDE), width * 0.75)
    painter.dots(xy[None, HEAD_JOINT], ["centre"], max(width * 1.2, 0.08 * cam.scale))


def _projected_box(points: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    q = points.reshape(-1, 3) @ basis.T
    return q[:, :2].min(axis=0), q[:, :2].max(axis=0)


# --------------------------------------------------------------------------------------
# Animation


@dataclass
class _Panel:
    motion: np.ndarray
    camera: _Camera
    background: Image.Image
    trail: np.ndarray  # (T, 2) projected pelvis on the floor


def _layout(
    motions: list[np.ndarray], captions: list[str], size: int, view: View, mode: str
) -> tuple[list[_Panel], int, Any]:
    """Panels with fixed cameras (one shared scale), their static backgrounds and the title height."""
    basis = view.basis()
    font = _font(max(10, size // 24))
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    wrapped = [_wrap(probe, c, font, size - 12) for c in captions]
    line_h = int(_font_px(font) * 1.25)
    title_h = 8 + line_h * max(1, max(len(w) for w in wrapped))
    margin = 0.06 * size
    boxes = []
    for m in motions:
        floor = m[:, [ROOT]].copy()
        floor[..., 1] = 0.0
        boxes.append(_projected_box(np.concatenate([m, floor], axis=1), basis))
    extent = max(float(np.max(hi - lo)) for lo, hi in boxes)
    scale = (size - 2 * margin) / max(extent, 0.5)
    panels = []
    for m, lines, (lo, hi) in zip(motions, wrapped, boxes, strict=True):
        cam = _Camera(basis, (lo + hi) / 2, scale, (size / 2, title_h + size / 2))
        bg = Image.new(mode, (size, title_h + size), _PALETTE["background"] if mode == "RGB" else _INDEX["background"])
        painter = _Painter(bg)
        lo_xz, hi_xz = m[:, :, [0, 2]].min(axis=(0, 1)), m[:, :, [0, 2]].max(axis=(0, 1))
        grid_xy, _ = cam.project(_floor_segments(lo_xz, hi_xz))
        painter.lines(grid_xy, "grid", 1)
        floor = m[:, ROOT].copy()
        floor[:, 1] = 0.0
        trail, _ = cam.project(floor)
        painter.polyline(trail, "trail_ahead", 2)
        for i, line in enumerate(lines):
            painter.text((6, 4 + i * line_h), line, font)
        panels.append(_Panel(m, cam, bg, trail))
    return panels, title_h, font


def render_frames(
    motions: Any,
    captions: Any = None,
    *,
    fps: float = 20.0,
    size: int = 320,
    view: View = View(),  # noqa: B008 (frozen dataclass)
    mode: str = "P",
) -> Iterator[Image.Image]:
    """Yield one image per frame: the motions side by side, each panel ``size`` pixels square
    below its caption. Shorter motions hold their last pose. ``mode``: ``"P"`` (palette) or ``"RGB"``."""
    items = _as_motions(motions)
    texts = _as_captions(captions, len(items))
    fps = _check_fps(fps)
    size = _check_pixels(size, "size")
    if mode not in ("P", "RGB"):
        raise ValueError(f"mode={mode!r}: expected 'P' or 'RGB'")
    panels, title_h, font = _layout(items, texts, size, view, mode)
    width = max(2.0, size / 110)
    n_frames = max(len(m) for m in items)
    palette = [v for rgb in _PALETTE.values() for v in rgb]
    for t in range(n_frames):
        frame = Image.new(mode, (size * len(panels), title_h + size))
        if mode == "P":
            frame.putpalette(palette)
        for k, panel in enumerate(panels):
            tile = panel.background.copy()
            painter = _Painter(tile)
            i = min(t, len(panel.motion) - 1)
            painter.polyline(panel.trail[: i + 1], "trail_behind", 2)
            _draw_body(painter, panel.camera, panel.motion[i], width)
            painter.text((6, title_h + size - _font_px(font) - 6), f"{i / fps:5.2f} s", font)
            frame.paste(tile, (k * size, 0))
        yield frame


def ffmpeg_executable() -> str | None:
    """The ffmpeg of the ``imageio-ffmpeg`` package, else one on ``PATH``, else None."""
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def _write_mp4(path: Path, frames: Iterator[Image.Image], fps: float) -> None:
    exe = ffmpeg_executable()
    if exe is None:
        raise RuntimeError(
            f"{path}: writing MP4 needs ffmpeg; install it with 'pip install imageio-ffmpeg' or write a .gif"
        )
    first = next(frames)
    w, h = first.size
    pad_w, pad_h = w + w % 2, h + h % 2  # yuv420p needs even sizes
    cmd = [exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{pad_w}x{pad_h}",
           "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "20",
           "-threads", "1", "-f", "mp4", str(path)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for img in _chain(first, frames):
            canvas = Image.new("RGB", (pad_w, pad_h), _PALETTE["background"])
            canvas.paste(img.convert("RGB"), (0, 0))
            proc.stdin.write(canvas.tobytes())
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise RuntimeError(f"{path}: ffmpeg failed: {err.strip()[-500:]}")
    except BaseException:
        proc.kill()
        proc.wait()
        raise


def _chain(first: Image.Image, rest: Iterator[Image.Image]) -> Iterator[Image.Image]:
    yield first
    yield from rest


def save_preview(
    path: str | Path,
    motions: Any,
    captions: Any = None,
    *,
    fps: float = 20.0,
    size: int = 320,
    view: View = View(),  # noqa: B008 (frozen dataclass)
) -> Path:
    """Write an animated stick-figure preview; the format follows the suffix (``.gif`` or ``.mp4``).

    Args:
        path: output file (temporary file, then rename).
        motions: one ``(T, 22, 3)`` array (metres, Y up) or a sequence of them, drawn side by side.
        captions: one caption per motion (titles), or None.
        fps: playback rate (GIF stores it in 10 ms steps).
        size: pixel size of each panel's square drawing area.
        view: camera direction.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"{path}: unsupported preview format {path.suffix!r}; use .gif or .mp4")
    fps = _check_fps(fps)
    with atomic_path(path) as tmp:
        if suffix == ".gif":
            frames = list(render_frames(motions, captions, fps=fps, size=size, view=view, mode="P"))
            frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                           duration=int(round(1000.0 / fps)), loop=0, optimize=False)  # fmt: skip
        else:
            _write_mp4(tmp, render_frames(motions, captions, fps=fps, size=size, view=view, mode="RGB"), fps)
    return path


# --------------------------------------------------------------------------------------
# Filmstrip


def save_filmstrip(
    path: str | Path,
    motions: Any,
    captions: Any = None,
    *,
    frames: int = 8,
    cell: int = 160,
    fps: float = 20.0,
    view: View = View(),  # noqa: B008 (frozen dataclass)
    supersample: int = 2,
) -> Path:
    """Write a PNG with ``frames`` evenly spaced poses of each motion (one row per motion).

    Each row starts with its caption; each cell follows the pelvis and shows the time.
    The scale is shared by every cell, so body sizes compare across rows.
    """
    items = _as_motions(motions)
    texts = _as_captions(captions, len(items))
    fps = _check_fps(fps)
    if not (isinstance(frames, int) and frames >= 1):
        raise ValueError(f"frames={frames!r}: expected a positive whole number")
    cell = _check_pixels(cell, "cell")
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"{path}: a filmstrip is written as .png")
    basis = view.basis()
    k = max(1, int(supersample))
    font = _font(max(10, cell // 12) * k)
    small = _font(max(9, cell // 14) * k)
    probe = ImageDraw.Draw(Image.new("L", (1, 1)))
    total_w = cell * frames
    wrapped = [_wrap(probe, c, font, (total_w - 12) * k, max_lines=2) if c else [] for c in texts]
    line_h = int(_font_px(font) * 1.25 / k)
    # One scale for all cells: the largest pose extent around the pelvis's floor point.
    lows, highs = [], []
    for m in items:
        rel = m - m[:, [ROOT]] * np.array([1.0, 0.0, 1.0])
        lo, hi = _projected_box(rel, basis)
        floor_lo, floor_hi = _projected_box(np.zeros((1, 3)), basis)
        lows.append(np.minimum(lo, floor_lo))
        highs.append(np.maximum(hi, floor_hi))
    lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
    scale = 0.88 * cell / max(float(np.max(hi - lo)), 0.5)
    centre_offset = (lo + hi) / 2
    row_heights = [6 + line_h * len(w) + cell for w in wrapped]
    image = Image.new("RGB", (total_w * k, sum(row_heights) * k), _PALETTE["background"])
    painter = _Painter(image, k)
    width = max(2.0, cell / 80)
    top = 0
    for m, lines, row_h in zip(items, wrapped, row_heights, strict=True):
        for i, line in enumerate(lines):
            painter.text((6, top + 3 + i * line_h), line, font)
        cells_top = top + row_h - cell
        floor = m[:, ROOT].copy()
        floor[:, 1] = 0.0
        for c, t in enumerate(np.linspace(0, len(m) - 1, frames).round().astype(int)):
            follow = floor[t] @ basis[:2].T
            cam = _Camera(basis, follow + centre_offset, scale, (c * cell + cell / 2, cells_top + cell / 2))
            lo_xz, hi_xz = floor[t, [0, 2]] - 2.0, floor[t, [0, 2]] + 2.0
            grid_xy, _ = cam.project(_floor_segments(lo_xz, hi_xz))
            _clip_draw_lines(painter, grid_xy, "grid", 1, (c * cell, cells_top, (c + 1) * cell, cells_top + cell))
            trail, _ = cam.project(floor[: t + 1])
            box = (c * cell, cells_top, (c + 1) * cell, cells_top + cell)
            _clip_draw_lines(painter, np.stack([trail[:-1], trail[1:]], axis=1), "trail_behind", 2, box)
            _draw_body(painter, cam, m[t], width)
            painter.text((c * cell + 4, cells_top + cell - _font_px(small) / k - 4), f"{t / fps:.2f} s", small)
        # Cell separators keep neighbouring cells' grids apart.
        seps = np.array([[[c * cell, cells_top], [c * cell, cells_top + cell]] for c in range(1, frames)], float)
        if len(seps):
            painter.lines(seps, "shadow", 1)
        top += row_h
    if k > 1:
        image = image.resize((total_w, sum(row_heights)), Image.Resampling.LANCZOS)
    with atomic_path(path) as tmp:
        image.save(tmp, format="PNG")
    return path


def _clip_draw_lines(painter: _Painter, segments: np.ndarray, name: str, width: float, box: tuple) -> None:
    """Draw only the part of each segment inside ``box`` (x0, y0, x1, y1) (Liang-Barsky)."""
    x0, y0, x1, y1 = box
    p, q = segments[:, 0], segments[:, 1]
    d = q - p
    t0, t1 = np.zeros(len(p)), np.ones(len(p))
    for axis, lo, hi in ((0, x0, x1), (1, y0, y1)):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo - p[:, axis]) / d[:, axis]
            tb = (hi - p[:, axis]) / d[:, axis]
        parallel = d[:, axis] == 0
        inside = (p[:, axis] >= lo) & (p[:, axis] <= hi)
        t_enter = np.where(parallel, np.where(inside, 0.0, 2.0), np.minimum(ta, tb))
        t_leave = np.where(parallel, np.where(inside, 1.0, -1.0), np.maximum(ta, tb))
        t0, t1 = np.maximum(t0, t_enter), np.minimum(t1, t_leave)
    keep = t0 < t1
    clipped = np.stack([p + t0[:, None] * d, p + t1[:, None] * d], axis=1)[keep]
    painter.lines(clipped, name, width)
