"""``mdd generate`` end to end on a tiny saved pipeline, and its one-line errors (exit code 2)."""

from __future__ import annotations

import errno
import json
import re

import numpy as np
import pytest
import torch
from test_pipeline import tiny_pipeline

from mdd_core import cli, generate
from mdd_core.mocap.bvh import read_bvh


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli") / "model"
    tiny_pipeline().save_pretrained(folder)
    return folder


def test_generate_writes_every_format(model, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli.main(["generate", "a person walks forward", "--model", str(model), "--frames", "48", "--samples", "2",
                   "--steps", "2", "--seed", "3", "--out", str(out), "--format", "npy,bvh,gif,png", "--quiet"])
    assert rc == 0, capsys.readouterr().err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["generation.json", "preview.gif", "preview.png", "sample_00.bvh", "sample_00.npy",
                     "sample_01.bvh", "sample_01.npy"]
    joints = np.load(out / "sample_01.npy")
    assert joints.shape == (48, 22, 3) and joints.dtype == np.float32 and np.isfinite(joints).all()
    bvh = read_bvh(out / "sample_00.bvh")
    assert bvh.num_frames == 48
    record = json.loads((out / "generation.json").read_text())
    assert (record["prompt"], record["frames"], record["seed"], record["steps"]) == ("a person walks forward", 48, 3, 2)
    assert len(record["tokens"]) == 2 and len(record["tokens"][0]) == 12
    # the same seed repeats exactly; seconds are converted to frames
    again = tmp_path / "again"
    assert cli.main(["generate", "--prompt", "a person walks forward", "--model", str(model), "--length", "2.4",
                     "--samples", "2", "--steps", "2", "--seed", "3", "--out", str(again), "--format", "npy",
                     "--quiet"]) == 0
    assert np.load(again / "sample_00.npy").shape == (48, 22, 3)
    assert np.array_equal(np.load(again / "sample_01.npy"), joints)
    assert "2 sample(s) of 48 frames" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "message"), [
    (["   "], "--prompt is empty"),
    ([], "give a prompt"),
    (["walk", "--prompt", "run"], "give the prompt once"),
    (["walk", "--seconds", "700"], "--seconds must be 2..600 seconds"),
    (["walk", "--length", "1.5"], "--seconds must be 2..600 seconds"),
    (["walk", "--frames", "42"], "--frames must be 40..12000 frames and a multiple of 4"),
    (["walk", "--samples", "0"], "--samples must be a whole number 1..64"),
    (["walk", "--samples", "65"], "--samples must be a whole number 1..64"),
    (["walk", "--scale", "-1"], "--scale"),
    (["walk", "--steps", "11"], "--steps must be a whole number 1..10"),
    (["walk", "--overlap", "40"], "--overlap must be a whole number of tokens 0..39"),
    (["walk", "--device", "tpu"], "device 'tpu': expected"),
    (["walk", "--format", "npy,fbx"], "--format"),
    (["walk " * 600], "prompt has .* tokens"),
])  # fmt: skip
def test_bad_input_is_one_line_and_exit_code_2(model, tmp_path, capsys, argv, message):
    rc = cli.main(["generate", *argv, "--model", str(model), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("mdd generate: error: ")
    assert re.search(message, err), err
    assert not (tmp_path / "o").exists()  # nothing written for bad input


def test_missing_or_invalid_model_folder(tmp_path, capsys, monkeypatch):
    assert cli.main(["generate", "walk", "--model", str(tmp_path / "none")]) == 2
    assert "not a pipeline folder" in capsys.readouterr().err
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "model_index.json").write_text("{ not json")
    assert cli.main(["generate", "walk", "--model", str(tmp_path / "bad")]) == 2
    assert "model_index.json: not valid JSON" in capsys.readouterr().err
    # the embedded default model missing from the installation: said plainly (where it looked), nothing generated
    monkeypatch.setattr(generate, "DEFAULT_MODEL_DIR", tmp_path / "default_model")
    assert cli.main(["generate", "walk", "--model", str(tmp_path / "default_model"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "the default model is not in this installation" in err and str(tmp_path / "default_model") in err
    assert not (tmp_path / "o").exists()


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and err.startswith("mdd generate: error: "), err
    return err


def test_an_out_that_is_a_file_is_refused_and_left_alone(model, tmp_path, capsys):
    target = tmp_path / "taken"
    target.write_text("mine")
    assert cli.main(["generate", "walk", "--model", str(model), "--out", str(target), "--steps", "1"]) == 2
    assert "exists and is not a folder" in _one_line_error(capsys) and target.read_text() == "mine"


def test_mp4_without_ffmpeg_is_refused_before_generating(model, tmp_path, capsys, monkeypatch):
    from mdd_core.export import preview

    monkeypatch.setattr(preview, "ffmpeg_executable", lambda: None)
    out = tmp_path / "o"
    assert cli.main(["generate", "walk", "--model", str(model), "--out", str(out), "--format", "npy,mp4"]) == 2
    assert "needs ffmpeg" in _one_line_error(capsys) and not out.exists()


def test_a_folder_that_cannot_be_written_is_refused_before_generating(model, tmp_path, capsys, monkeypatch):
    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(generate.tempfile, "mkdtemp", read_only)
    out = tmp_path / "o"
    assert cli.main(["generate", "walk", "--model", str(model), "--out", str(out), "--quiet"]) == 2
    assert "cannot write there (Read-only file system)" in _one_line_error(capsys)


@pytest.mark.parametrize("when", ["writing a sample", "moving into place"])
def test_a_full_disk_while_writing_leaves_nothing(model, tmp_path, capsys, monkeypatch, when):
    """Some files are written, then the disk fills: one line, exit 2, and no partial output anywhere."""
    real_write, real_replace = generate.write_outputs, generate.os.replace
    calls = []

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")

    def write_then_fail(out, folder, formats):
        real_write(out, folder, ["npy"])  # complete files in the temporary folder ...
        full()  # ... then the next one fails

    def replace_then_fail(src, dst):
        calls.append(dst)
        if len(calls) > 1:
            full()
        real_replace(src, dst)

    if when == "writing a sample":
        monkeypatch.setattr(generate, "write_outputs", write_then_fail)
    else:
        monkeypatch.setattr(generate.os, "replace", replace_then_fail)
    out = tmp_path / "o"
    argv = ["generate", "walk", "--model", str(model), "--out", str(out), "--steps", "1", "--samples", "2",
            "--format", "npy", "--quiet"]
    assert cli.main(argv) == 2
    assert "writing the outputs failed (No space left on device)" in _one_line_error(capsys)
    assert not out.exists()  # what was moved in is taken out again, and the folder it made is gone too
