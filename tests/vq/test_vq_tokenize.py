import argparse
import json

import pytest
import torch
from vq_helpers import tiny_config, tiny_model

from mdd_core.data.humanml3d import HumanML3DFolder
from mdd_core.errors import CheckpointError
from mdd_core.vq import tokenize


def _saved_model(dataset, folder):
    model = tiny_model()
    mean, std = HumanML3DFolder(dataset).mean_std()
    model.set_normalization(torch.from_numpy(mean), torch.from_numpy(std))
    model.train()(torch.randn(4, 64, 263))  # initialise the codebook
    model.eval().save_pretrained(folder)
    return model


def _run(vq, data, out, *extra):
    p = argparse.ArgumentParser()
    tokenize.add_arguments(p)
    return tokenize.run(p.parse_args(["--vq", str(vq), "--data", str(data), "--out", str(out), *extra]))


def test_tokenize_a_dataset(synthetic_dataset, tmp_path):
    model = _saved_model(synthetic_dataset, tmp_path / "vq")
    assert _run(tmp_path / "vq", synthetic_dataset, tmp_path / "cache", "--batch-size", "3") == 0
    folder = HumanML3DFolder(synthetic_dataset)
    info = json.loads((tmp_path / "cache" / "cache.json").read_text())
    assert info["vq_config_sha256"] == tokenize.config_hash(model.config)
    for split in ("train", "val", "test"):
        ts = tokenize.load_token_split(tmp_path / "cache", split, config=model.config)
        assert ts.ids == folder.ids(split) and info["splits"][split]["clips"] == len(ts.ids)
        for clip_id, frames, tokens in zip(ts.ids, ts.frames.tolist(), ts.tokens, strict=True):
            motion = torch.from_numpy(folder.load_motion(clip_id))
            assert frames == len(motion) - len(motion) % 4 and len(tokens) == frames // 4
            alone = model.encode(model.normalize(motion[:frames])[None])[0]
            assert torch.equal(alone, tokens)


def test_cache_refuses_another_config_and_foreign_files(synthetic_dataset, tmp_path):
    _saved_model(synthetic_dataset, tmp_path / "vq")
    _run(tmp_path / "vq", synthetic_dataset, tmp_path / "cache", "--splits", "val")
    with pytest.raises(CheckpointError, match="another VQ-VAE config"):
        tokenize.load_token_split(tmp_path / "cache", "val", config=tiny_config(nb_code=64))
    with pytest.raises(CheckpointError, match="tokens_train.safetensors"):
        tokenize.load_token_split(tmp_path / "cache", "train")
    (tmp_path / "cache" / "cache.json").write_text('{"format": "other"}')
    with pytest.raises(CheckpointError, match="not a token cache"):
        tokenize.load_token_split(tmp_path / "cache", "val")


def test_feature_width_mismatch_is_an_error(synthetic_dataset, tmp_path):
    m = tiny_model(input_dim=251)
    m.save_pretrained(tmp_path / "kit_vq")
    with pytest.raises(ValueError, match="expects 251"):
        _run(tmp_path / "kit_vq", synthetic_dataset, tmp_path / "cache")
