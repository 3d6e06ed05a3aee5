"""The captioner's data: rendered frames (``blender_addon.render``'s folders) paired with captions.

``FRAMES/<clip_id>/frame_00.png ...`` as the renderer writes them; a clip counts as rendered when it
has ``frames.json`` and at least ``num_frames`` PNGs. Frames are resized to the model's image size
(bicubic) and normalised with its mean/std. Training pairs are (clip, whole-clip caption) of a
split of a curated dataset; sub-span captions (``start#end`` non-zero) describe part of a clip the
frames do not single out and are left out.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError


def frame_files(folder: Path, num_frames: int) -> list[Path]:
    """The first ``num_frames`` PNGs of a rendered clip, in order; a clip with fewer is an error."""
    files = sorted(folder.glob("frame_*.png"))
    if not (folder / "frames.json").is_file() or len(files) < num_frames:
        raise DatasetError(f"{folder}: not a rendered clip with {num_frames} frames "
                           "(render it with python -m blender_addon.render)")
    return files[:num_frames]


def load_frames_uint8(folder: str | os.PathLike, num_frames: int, size: int, crop: float = 1.0) -> np.ndarray:
    """(F, 3, size, size) uint8 frames of one rendered clip: the central ``crop`` share of each
    frame (the renderer's camera follows the pelvis, so the body is at the centre), resized."""
    from PIL import Image

    if not 0.0 < crop <= 1.0:
        raise ValueError(f"crop must be in (0, 1], got {crop}")
    out = np.empty((num_frames, 3, size, size), dtype=np.uint8)
    for k, path in enumerate(frame_files(Path(folder), num_frames)):
        with Image.open(path) as im:
            im = im.convert("RGB")
            if crop < 1.0:
                w, h = im.size
                cw, ch = round(w * crop), round(h * crop)
                left, top = (w - cw) // 2, (h - ch) // 2
                im = im.crop((left, top, left + cw, top + ch))
            if im.size != (size, size):
                im = im.resize((size, size), Image.Resampling.BICUBIC)
            out[k] = np.asarray(im).transpose(2, 0, 1)
    return out


def normalise(frames: np.ndarray | torch.Tensor, mean: Sequence[float], std: Sequence[float]) -> torch.Tensor:
    """uint8 (..., 3, S, S) -> float32 ``(x / 255 - mean) / std`` per channel."""
    x = torch.as_tensor(np.asarray(frames) if not torch.is_tensor(frames) else frames).float() / 255.0
    m = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(3, 1, 1)
    return (x - m) / s


def rendered_clips(frames_root: str | os.PathLike, num_frames: int) -> list[str]:
    """Clip ids under ``frames_root`` that are completely rendered, sorted."""
    root = Path(frames_root)
    if not root.is_dir():
        raise DatasetError(f"{root}: frames folder not found")
    out = []
    for d in sorted(root.iterdir()):
        if d.is_dir() and not d.name.startswith(".") and (d / "frames.json").is_file():
            if len(list(d.glob("frame_*.png"))) >= num_frames:
                out.append(d.name)
    return out


@dataclasses.dataclass
class CaptionPairs:
    """Clips of one split with frames held in memory (uint8) and their whole-clip captions."""

    clip_ids: list[str]
    frames: np.ndarray  # (N, F, 3, S, S) uint8
    captions: list[list[str]]  # per clip
    pairs: list[tuple[int, int]]  # (clip index, caption index)

    def __len__(self) -> int:
        return len(self.pairs)

    @classmethod
    def load(cls, frames_root: str | os.PathLike, dataset: HumanML3DFolder, split: str, num_frames: int,
             size: int, crop: float = 1.0) -> CaptionPairs:
        rendered = set(rendered_clips(frames_root, num_frames))
        ids, captions = [], []
        for clip_id in dataset.ids(split):
            if clip_id not in rendered:
                continue
            try:
                texts = [c.text for c in dataset.load_captions(clip_id) if c.whole_clip and c.text]
            except DatasetError:
                continue
            if texts:
                ids.append(clip_id)
                captions.append(texts)
        if not ids:
            raise DatasetError(f"{frames_root}: no rendered clip of {dataset.root} split {split!r} has a whole-clip "
                               "caption")
        frames = np.stack([load_frames_uint8(Path(frames_root) / c, num_frames, size, crop) for c in ids])
        pairs = [(i, k) for i, texts in enumerate(captions) for k in range(len(texts))]
        return cls(ids, frames, captions, pairs)

    def batch(self, indices: Sequence[int], mean: Sequence[float], std: Sequence[float]
              ) -> tuple[torch.Tensor, list[str]]:
        """Pairs ``indices`` -> normalised frames (B, F, 3, S, S) and their captions."""
        clips = [self.pairs[int(i)][0] for i in indices]
        texts = [self.captions[c][k] for c, k in (self.pairs[int(i)] for i in indices)]
        return normalise(self.frames[clips], mean, std), texts


def augment_frames(frames: torch.Tensor, generator: torch.Generator, *, min_scale: float = 0.8,
                   max_shift: float = 0.1) -> torch.Tensor:
    """Random zoom and shift of whole clips (B, F, 3, S, S), the same for every frame of a clip.

    The renders put the camera at one fixed distance and direction; zooming and shifting the view
    keeps the motion (and its left/right, which a flip would swap) while the vision encoder sees
    framings it cannot memorise. ``generator`` makes a step's augmentation a function of the step.
    """
    b, f, c, s, _ = frames.shape
    scale = min_scale + (1.0 - min_scale) * torch.rand(b, generator=generator)
    shift = (torch.rand(b, 2, generator=generator) * 2 - 1) * max_shift
    theta = torch.zeros(b, 2, 3)
    theta[:, 0, 0] = theta[:, 1, 1] = scale
    theta[:, :, 2] = shift
    grid = F.affine_grid(theta.repeat_interleave(f, dim=0), [b * f, c, s, s], align_corners=False)
    out = F.grid_sample(frames.reshape(b * f, c, s, s), grid, mode="bilinear",
                                      padding_mode="border", align_corners=False)
    return out.view(b, f, c, s, s)

