"""Frames on disk -> batches; caption-train on the shared loop (tiny, a few steps; exact resume)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from captioner_helpers import CAPTIONS, NUM_FRAMES

from mdd_core.captioner.data import CaptionPairs, load_frames_uint8, normalise, rendered_clips
from mdd_core.captioner.model import CLIP_MEAN, CLIP_STD, MotionCaptioner
from mdd_core.captioner.train import CaptionTrainOptions, train_captioner
from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import DatasetError


def test_frames_load_resized_and_normalised(frames_dir):
    raw = load_frames_uint8(frames_dir / "walk", NUM_FRAMES, 32)
    assert raw.shape == (NUM_FRAMES, 3, 32, 32) and raw.dtype == np.uint8
    x = normalise(raw, CLIP_MEAN, CLIP_STD)
    np.testing.assert_allclose(float(x[0, 0, 0, 0]), (raw[0, 0, 0, 0] / 255 - CLIP_MEAN[0]) / CLIP_STD[0], rtol=1e-5)
    with pytest.raises(DatasetError, match="not a rendered clip with 9 frames"):
        load_frames_uint8(frames_dir / "walk", 9, 32)


def test_pairs_are_rendered_clips_with_whole_clip_captions(frames_dir, dataset_dir):
    (frames_dir / ".walk.tmp-x").mkdir()  # an interrupted render is not a clip
    assert rendered_clips(frames_dir, NUM_FRAMES) == sorted(CAPTIONS)
    train = CaptionPairs.load(frames_dir, HumanML3DFolder(dataset_dir), "train", NUM_FRAMES, 32)
    assert train.clip_ids == ["walk", "jump", "wave"] and len(train) == 6
    frames, texts = train.batch([0, 5], CLIP_MEAN, CLIP_STD)
    assert frames.shape == (2, NUM_FRAMES, 3, 32, 32) and texts == [CAPTIONS["walk"][0], CAPTIONS["wave"][1]]


def _opts(frames_dir, dataset_dir, **kw):
    base = dict(frames=str(frames_dir), dataset=str(dataset_dir), num_frames=NUM_FRAMES, image_size=32, width=32,
                layers=1, steps=6, batch_size=2, lr=3e-3, warmup_steps=1, val_every=3, seed=1)
    return CaptionTrainOptions(**{**base, **kw})


@pytest.mark.slow  # three training runs, ~4 s
def test_train_writes_a_loadable_captioner_and_resumes_exactly(frames_dir, dataset_dir, tmp_path):
    straight = tmp_path / "straight"
    summary = train_captioner(_opts(frames_dir, dataset_dir), straight, progress=False)
    assert summary["step"] == 6 and summary["train_pairs"] == 6 and summary["val_pairs"] == 1
    model = MotionCaptioner.from_pretrained(straight / "captioner")
    log = [json.loads(line) for line in (straight / "metrics.jsonl").read_text().splitlines()]
    assert any("val_loss" in row for row in log)
    assert (straight / "tokenizer" / "tokenizer.json").is_file()

    split = tmp_path / "split"
    first = train_captioner(_opts(frames_dir, dataset_dir), split, progress=False, stop_after=3)
    assert first["step"] == 3 and not (split / "captioner").exists()
    with pytest.raises(ValueError, match="not empty"):
        train_captioner(_opts(frames_dir, dataset_dir), split, progress=False)
    with pytest.raises(ValueError, match="other options"):
        train_captioner(_opts(frames_dir, dataset_dir, lr=1e-3), split, resume=True, progress=False)
    train_captioner(_opts(frames_dir, dataset_dir), split, resume=True, progress=False)
    resumed = MotionCaptioner.from_pretrained(split / "captioner")
    for (name, a), b in zip(model.state_dict().items(), resumed.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)


def test_paper_preset_without_blip2_is_refused():
    with pytest.raises(ValueError, match="--blip2"):
        CaptionTrainOptions(preset="paper")


def test_select_val_loss_keeps_the_weights_of_the_best_validation(frames_dir, dataset_dir, tmp_path):
    from mdd_core.captioner.train import BEST

    out = tmp_path / "run"
    summary = train_captioner(_opts(frames_dir, dataset_dir, steps=6, val_every=2, select="val_loss"), out,
                              progress=False)
    log = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    vals = {row["step"]: row["val_loss"] for row in log if "val_loss" in row}
    best_step = min(vals, key=vals.get)
    assert summary["selected"] == {"step": best_step, "val_loss": vals[best_step]}
    chosen = MotionCaptioner.from_pretrained(out / "captioner")
    best = MotionCaptioner.from_pretrained(out / BEST)
    for (name, a), b in zip(chosen.state_dict().items(), best.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, msg=name)
    with pytest.raises(ValueError, match="select"):
        _opts(frames_dir, dataset_dir, select="best")


def test_augmentation_zooms_and_shifts_whole_clips_alike():
    from mdd_core.captioner.data import augment_frames

    still = torch.rand(1, 1, 3, 16, 16).expand(2, 3, 3, 16, 16).contiguous()  # every frame the same image
    out = augment_frames(still, torch.Generator().manual_seed(0))
    assert out.shape == still.shape
    torch.testing.assert_close(out[:, 0], out[:, 2])  # one framing per clip, for all its frames
    assert not torch.allclose(out[0], out[1])  # clips get their own
    again = augment_frames(still, torch.Generator().manual_seed(0))
    torch.testing.assert_close(out, again)
    identity = augment_frames(still, torch.Generator().manual_seed(0), min_scale=1.0, max_shift=0.0)
    torch.testing.assert_close(identity, still, atol=1e-5, rtol=0)


def test_crop_reads_the_centre_of_each_frame(tmp_path):
    from PIL import Image

    d = tmp_path / "clip"
    d.mkdir()
    img = np.zeros((40, 40, 3), np.uint8)
    img[10:30, 10:30] = 255  # the centre half is white, the border black
    Image.fromarray(img).save(d / "frame_00.png")
    (d / "frames.json").write_text("{}")
    full = load_frames_uint8(d, 1, 40)
    centre = load_frames_uint8(d, 1, 20, crop=0.5)
    assert full.mean() < 100 and (centre == 255).all()
    with pytest.raises(ValueError, match="crop"):
        load_frames_uint8(d, 1, 20, crop=0.0)
