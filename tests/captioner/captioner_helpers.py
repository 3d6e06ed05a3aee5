"""Helpers of the captioner tests: tiny captioners, fake rendered frames, a tiny dataset."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from mdd_core.captioner.model import CaptionerConfig, MotionCaptioner, build_word_tokenizer
from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter

FIXTURES = Path(__file__).resolve().parent.parent / "fixtures" / "humanml3d_repr"
NUM_FRAMES, SIZE = 4, 32
CAPTIONS = {
    "walk": ["a person walks forward.", "someone walks straight ahead"],
    "jump": ["a person jumps up and down", "a person hops in place"],
    "wave": ["a person waves the left hand", "someone waves with the left arm"],
    "sit": ["a person sits down, then stands up"],
}
SPLITS = {"walk": "train", "jump": "train", "wave": "train", "sit": "val"}


def tiny_model(seed: int = 0, texts=None) -> MotionCaptioner:
    tok = build_word_tokenizer(texts or [t for caps in CAPTIONS.values() for t in caps])
    torch.manual_seed(seed)
    config = CaptionerConfig.tiny(len(tok), num_frames=NUM_FRAMES, image_size=SIZE, width=32, layers=1,
                                  max_caption_tokens=16)
    return MotionCaptioner(config, tok)


def write_frames(root: Path, clip_ids, num_frames: int = NUM_FRAMES, size: int = 24) -> Path:
    """Rendered-looking clip folders: a bright square that moves differently in each clip."""
    from PIL import Image

    for n, clip_id in enumerate(clip_ids):
        d = root / clip_id
        d.mkdir(parents=True)
        for k in range(num_frames):
            img = np.full((size, size, 3), 40, np.uint8)
            x = (3 * k * (n + 1)) % (size - 6)
            img[4 + n : 10 + n, x : x + 6] = (200, 60 + 40 * n, 255 - 50 * n)
            Image.fromarray(img).save(d / f"frame_{k:02d}.png")
        (d / "frames.json").write_text(json.dumps({"source_frames": list(range(num_frames))}))
    return root


def fixture_features() -> np.ndarray:
    return np.load(FIXTURES / "03_jump.npz")["features"].astype(np.float32)


def fixture_joints() -> np.ndarray:
    return np.load(FIXTURES / "03_jump.npz")["recovered"].astype(np.float32)  # the features' joints


def write_dataset(root: Path, captions=CAPTIONS, splits=SPLITS, **info) -> Path:
    base, joints = fixture_features(), fixture_joints()
    defaults = dict(name=root.name, source="test mocap", licence="test licence", commercial_use=False)
    writer = DatasetWriter(root, DatasetInfo(**{**defaults, **info}))
    for n, (clip_id, texts) in enumerate(captions.items()):
        feats = base + 0.01 * n
        writer.add(clip_id, feats, joints, [Caption(t) for t in texts], splits[clip_id])
    writer.finish()
    return root
