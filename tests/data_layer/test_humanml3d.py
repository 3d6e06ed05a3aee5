"""The HumanML3D layout reader/writer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter, HumanML3DFolder
from mdd_core.errors import DatasetError


def _clip(rng: np.random.Generator, frames: int) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(size=(frames, 263)).astype(np.float32), rng.normal(size=(frames, 22, 3)).astype(np.float32)


def test_caption_line_round_trip() -> None:
    cap = Caption("a person walks forward.", ("a/DET", "person/NOUN", "walk/VERB", "forward/ADV"), 1.5, 4.0)
    back = Caption.from_line(cap.to_line())
    assert back.text == cap.text and back.tokens == cap.tokens and (back.start, back.end) == (1.5, 4.0)
    upstream = "a man kicks something with his left leg.#a/DET man/NOUN kick/VERB#0.0#0.0"
    parsed = Caption.from_line(upstream)
    assert parsed.whole_clip and parsed.tokens[2] == "kick/VERB"
    nan_times = Caption.from_line("a person jumps#a/DET person/NOUN jump/VERB#nan#nan")
    assert nan_times.whole_clip


def test_bad_caption_line_names_the_file() -> None:
    with pytest.raises(DatasetError, match="texts/x.txt"):
        Caption.from_line("no separators here", where="texts/x.txt")


def test_write_then_read(tmp_path) -> None:
    rng = np.random.default_rng(0)
    info = DatasetInfo(name="toy", source="synthetic", licence="CC0", commercial_use=True)
    writer = DatasetWriter(tmp_path / "toy", info)
    whole = Caption("a person waves.", ("a/DET", "person/NOUN", "wave/VERB"))
    span = Caption("a person jumps.", ("a/DET", "person/NOUN", "jump/VERB"), 0.5, 3.0)
    for k, split in enumerate(["train", "train", "val", "test"]):
        feats, joints = _clip(rng, 60 + 10 * k)
        writer.add(f"clip{k}", feats, joints, [whole, span] if k == 0 else [whole], split)
    root = writer.finish()
    assert not list(tmp_path.glob(".toy.*")), "temporary folder left behind"

    ds = HumanML3DFolder(root)
    assert ds.info.name == "toy" and ds.info.commercial_use
    assert ds.ids("train") == ["clip0", "clip1"] and ds.ids("test") == ["clip3"]
    mean, std = ds.mean_std()
    assert mean.shape == (263,) and std.dtype == np.float32
    items = list(ds.items("train"))
    names = sorted(i.name for i in items)
    assert names == ["1_clip0", "clip0", "clip1"]
    sub = next(i for i in items if i.name == "1_clip0")
    assert len(sub.motion) == 50  # 0.5 s .. 3.0 s at 20 fps
    np.testing.assert_array_equal(sub.motion, ds.load_motion("clip0")[10:60])
    assert json.loads((root / "dataset.json").read_text())["caption_kind"] == "curated"


def test_writer_refuses_bad_input_and_leaves_nothing(tmp_path) -> None:
    writer = DatasetWriter(tmp_path / "bad", DatasetInfo(name="bad"))
    with pytest.raises(DatasetError, match="features must be finite"):
        writer.add("c", np.full((50, 263), np.nan, np.float32), np.zeros((50, 22, 3)), [Caption("x")], "train")
    with pytest.raises(DatasetError, match="no clips"):
        writer.finish()
    assert not (tmp_path / "bad").exists() and not list(tmp_path.iterdir())


def test_reader_errors_name_the_folder(tmp_path) -> None:
    with pytest.raises(DatasetError, match="not found"):
        HumanML3DFolder(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="no new_joint_vecs"):
        HumanML3DFolder(tmp_path / "empty")


def test_unknown_caption_kind_is_refused() -> None:
    with pytest.raises(DatasetError, match="caption_kind"):
        DatasetInfo(name="x", caption_kind="handwritten")


def _upstream(root, width: int, *, mean: bool = True, motions: int = 1):
    """An upstream-style folder (no dataset.json) with ``width``-D features."""
    (root / "new_joint_vecs").mkdir(parents=True)
    for k in range(motions):
        np.save(root / "new_joint_vecs" / f"{k:06d}.npy", np.zeros((50, width), np.float32))
    if mean:
        np.save(root / "Mean.npy", np.zeros(width, np.float32))
        np.save(root / "Std.npy", np.ones(width, np.float32))
    return root


def test_upstream_skeleton_comes_from_the_data_not_the_folder_name(tmp_path) -> None:
    kit = HumanML3DFolder(_upstream(tmp_path / "HumanML3D", 251))  # a KIT-ML folder under another name
    assert (kit.info.skeleton, kit.info.fps, kit.skeleton.feature_dim) == ("kit", 12.5, 251)
    t2m = HumanML3DFolder(_upstream(tmp_path / "kit_copy", 263))
    assert (t2m.info.skeleton, t2m.info.fps) == ("t2m", 20.0)
    no_mean = HumanML3DFolder(_upstream(tmp_path / "plain", 251, mean=False))  # the first motion file decides
    assert no_mean.info.skeleton == "kit"
    with pytest.raises(DatasetError, match=r"Mean.npy: feature width 100 matches no known skeleton"):
        HumanML3DFolder(_upstream(tmp_path / "odd", 100))
    with pytest.raises(DatasetError, match="no dataset.json, Mean.npy or new_joint_vecs"):
        HumanML3DFolder(_upstream(tmp_path / "bare", 263, mean=False, motions=0))
