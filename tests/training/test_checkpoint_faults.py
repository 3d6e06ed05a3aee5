"""Corrupt, truncated and lost checkpoints, pointers and folders: refused clearly or recovered exactly."""

import json
import os
import shutil
import subprocess

import pytest
import torch
from training_helpers import batch_fn, loop_config, make_loss_fn, states_equal, tiny_vq

from mdd_core.errors import CheckpointError
from mdd_core.training.checkpoint import (
    CHECKSUMS,
    checkpoint_folders,
    latest_checkpoint,
    read_checkpoint,
    resume_checkpoint,
    verify_checksums,
    write_checkpoint,
)
from mdd_core.training.loop import fit


def _run(out, resume=False, stop_after=None, resume_intact=False, loss_fn=None, **cfg):
    model = tiny_vq()
    cfg = {"ckpt_every": 3, "keep_checkpoints": 3, **cfg}
    fit(model, loss_fn or make_loss_fn(), batch_fn(), loop_config(**cfg), out, resume=resume, stop_after=stop_after,
        resume_intact=resume_intact)
    return model


def _flip_bytes(path, count=64, seed=0):
    data = bytearray(path.read_bytes())
    gen = torch.Generator().manual_seed(seed)
    header = 8 + int.from_bytes(data[:8], "little")  # past the safetensors header: the load itself succeeds
    for i in torch.randint(header, len(data), (count,), generator=gen).tolist():
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("straight")).state_dict()


def test_every_file_of_a_checkpoint_has_a_checksum(tmp_path):
    folder = write_checkpoint(tmp_path, 3, {"w": torch.ones(4)}, None, {"rng": torch.zeros(2)}, {"x": 1})
    listed = json.loads((folder / CHECKSUMS).read_text())["files"]
    assert sorted(listed) == sorted(p.name for p in folder.iterdir() if p.name != CHECKSUMS)
    verify_checksums(folder)
    (folder / "stray.txt").write_text("x")
    with pytest.raises(CheckpointError, match="stray.txt: not listed"):
        verify_checksums(folder)
    (folder / "stray.txt").unlink()
    (folder / "state.safetensors").unlink()
    with pytest.raises(CheckpointError, match="state.safetensors: missing"):
        read_checkpoint(folder)


@pytest.mark.parametrize("damage", ["flip", "truncate", "empty", "delete_state_json"])
def test_a_corrupt_latest_checkpoint_names_the_intact_one_and_resumes_from_it(tmp_path, straight, damage):
    out = tmp_path / "run"
    _run(out, stop_after=9)  # checkpoints at 3, 6, 9
    newest = latest_checkpoint(out / "checkpoints")
    assert newest.name == "step_00000009"
    target = newest / ("state.json" if damage == "delete_state_json" else "model.safetensors")
    if damage == "flip":
        _flip_bytes(target)
    elif damage == "truncate":
        target.write_bytes(target.read_bytes()[: target.stat().st_size // 2])
    elif damage == "empty":
        target.write_bytes(b"")
    else:
        target.unlink()
    with pytest.raises(CheckpointError, match=r"step_00000009.*step_00000006 is intact.*--resume-intact"):
        _run(out, resume=True)
    resumed = _run(out, resume=True, resume_intact=True)
    assert states_equal(straight, resumed.state_dict()) == []
    assert (out / "checkpoints" / "step_00000009.corrupt").is_dir()  # kept aside, never resumed from
    assert latest_checkpoint(out / "checkpoints").name == "step_00000012"
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(1, 13))


def test_no_intact_checkpoint_is_a_clear_error(tmp_path):
    out = tmp_path / "run"
    _run(out, stop_after=6, keep_checkpoints=1)
    _flip_bytes(latest_checkpoint(out / "checkpoints") / "state.safetensors")
    with pytest.raises(CheckpointError, match="checksum mismatch.*no earlier intact checkpoint"):
        resume_checkpoint(out / "checkpoints", fall_back=True)


def test_a_lost_latest_pointer_is_recovered_from_the_step_folders(tmp_path, straight):
    out = tmp_path / "run"
    _run(out, stop_after=7)  # 3, 6 and the stop at 7
    (out / "checkpoints" / "latest").unlink()
    assert latest_checkpoint(out / "checkpoints").name == "step_00000007"
    with pytest.raises(CheckpointError, match="earlier run"):  # no mixing of two runs without --resume
        _run(out)
    assert states_equal(straight, _run(out, resume=True).state_dict()) == []


def test_version_1_checkpoints_without_checksums_still_resume(tmp_path):
    folder = write_checkpoint(tmp_path, 3, {"w": torch.ones(4)}, None, {}, {})
    (folder / CHECKSUMS).unlink()
    meta = json.loads((folder / "state.json").read_text())
    (folder / "state.json").write_text(json.dumps({**meta, "version": 1}))
    assert read_checkpoint(folder)[2]["step"] == 3
    assert [p.name for p in checkpoint_folders(tmp_path)] == ["step_00000003"]


def _make_read_only(folder):
    """chmod 0555, and for root (which chmod does not stop) the immutable attribute; None when neither works."""
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o555)
    if os.access(folder, os.W_OK) and os.geteuid() != 0:
        return None
    if os.geteuid() == 0:
        chattr = shutil.which("chattr")
        if chattr is None or subprocess.run([chattr, "+i", str(folder)], capture_output=True).returncode != 0:
            os.chmod(folder, 0o755)
            return None
        return lambda: subprocess.run([chattr, "-i", str(folder)], check=True)
    return lambda: None


def test_a_read_only_folder_is_refused_before_the_first_step(tmp_path):
    out = tmp_path / "run"
    undo = _make_read_only(out)
    if undo is None:
        pytest.skip("cannot make a folder read-only here")
    steps = []

    def loss_fn(model, x):
        steps.append(1)
        return make_loss_fn()(model, x)

    try:
        with pytest.raises(CheckpointError, match="run: not writable"):
            _run(out, loss_fn=loss_fn)
    finally:
        undo()
        os.chmod(out, 0o755)
    assert steps == []
