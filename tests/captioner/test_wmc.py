"""mdd wmc: render -> caption -> filter in one command (needs bpy: the render runs in a child process)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import pytest
import torch
from captioner_helpers import CAPTIONS, NUM_FRAMES, tiny_model, write_dataset

from mdd_core.captioner import render_cmd, wmc
from mdd_core.data.humanml3d import HumanML3DFolder


def test_render_command_runs_the_blender_module():
    cmd = render_cmd.render_command("DS", "FR", frames=4, size=32, split="val", limit=3, progress=False)
    assert cmd[:3] == [sys.executable, "-m", "blender_addon.render"]
    assert cmd[3:] == ["DS", "--out", "FR", "--frames", "4", "--size", "32", "--split", "val", "--limit", "3",
                       "--no-progress"]


def _tiny_evaluator(folder):
    from mdd_core.evaluation.bundle import save_evaluator_bundle
    from mdd_core.evaluation.evaluator import EvaluatorConfig, MotionTextEvaluator
    from mdd_core.evaluation.words import WordVectorizer

    torch.manual_seed(0)
    config = EvaluatorConfig(dim_word=8, dim_text_hidden=8, dim_motion_hidden=8, dim_coemb_hidden=8,
                             dim_movement_enc_hidden=8, dim_movement_latent=8)
    words = ["sos", "eos", "unk", "a", "person", "walk", "jump", "wave"]
    vectors = np.random.default_rng(0).normal(size=(len(words), 8)).astype(np.float32)
    save_evaluator_bundle(folder, MotionTextEvaluator(config), WordVectorizer(words, vectors),
                          {"tagger": "lexicon"}, {})
    return folder


@pytest.mark.blender
def test_wmc_builds_an_automatic_dataset_from_motions(tmp_path):
    pytest.importorskip("bpy")
    motions = write_dataset(tmp_path / "motions", source="unlabelled mocap", licence="research only")
    captioner = tiny_model().save_pretrained(tmp_path / "captioner")
    evaluator = _tiny_evaluator(tmp_path / "evaluator")
    p = argparse.ArgumentParser()
    wmc.add_arguments(p)
    out = tmp_path / "auto"
    argv = ["--motions", str(motions), "--captioner", str(captioner), "--evaluator", str(evaluator),
            "--out", str(out), "--threshold", "1e9", "--size", "32", "--per-clip", "2", "--no-progress"]
    assert wmc.run(p.parse_args(argv)) == 0
    auto = HumanML3DFolder(out)
    assert auto.info.caption_kind == "automatic" and auto.info.licence == "research only"
    frames = tmp_path / "auto.work" / "frames"
    assert sorted(d.name for d in frames.iterdir() if d.is_dir()) == sorted(CAPTIONS)
    assert len(list((frames / "walk").glob("frame_*.png"))) == NUM_FRAMES
    pairs = json.loads((out / "wmc.json").read_text())["pairs"]
    assert pairs and all(p["kept"] and p["mm_dist"] > 0 for p in pairs)
    assert set(auto.ids("train")) | set(auto.ids("val")) == set(CAPTIONS)


def test_uncaptioned_by_selects_clips_without_captions_of_those_origins(tmp_path):
    motions = write_dataset(tmp_path / "motions")
    rows = ["clip_id\tcaption_no\torigin\tcaption", "walk\t0\thumanml3d\ta person walks forward.",
            "jump\t0\tmotion\ta person jumps up and down", "wave\t0\tkitml\ta person waves the left hand",
            "sit\t0\tcmu_description\ta person sits down, then stands up"]
    (motions / "captions.tsv").write_text("\n".join(rows) + "\n")
    source = HumanML3DFolder(motions)
    ids = ["walk", "jump", "wave", "sit"]
    assert wmc.without_captions_of(source, ids, ["humanml3d", "kitml"]) == ["jump", "sit"]
    assert wmc.without_captions_of(source, ids, ["motion"]) == ["walk", "wave", "sit"]
    (motions / "captions.tsv").unlink()
    with pytest.raises(ValueError, match="captions.tsv not found"):
        wmc.without_captions_of(source, ids, ["humanml3d"])


@pytest.mark.blender
def test_wmc_from_a_folder_of_mocap_files_imports_then_captions_into_train(tmp_path):
    pytest.importorskip("bpy")
    import shutil
    from pathlib import Path

    cmu = Path(__file__).resolve().parent.parent / "data" / "mocap" / "cmu"
    mocap = tmp_path / "mocap"
    mocap.mkdir()
    for name in ("bvh_max/131_01.bvh.xz", "bvh_daz/16_02.bvh.xz"):  # long enough for a window (>= 2 s)
        shutil.copy(cmu / name, mocap)
    captioner = tiny_model().save_pretrained(tmp_path / "captioner")
    evaluator = _tiny_evaluator(tmp_path / "evaluator")
    p = argparse.ArgumentParser()
    wmc.add_arguments(p)
    out = tmp_path / "auto"
    argv = ["--motions", str(mocap), "--captioner", str(captioner), "--evaluator", str(evaluator), "--out", str(out),
            "--threshold", "1e9", "--size", "32", "--per-clip", "1", "--no-progress", "--out-split", "train",
            "--licence", "CMU (no restriction)", "--commercial"]
    assert wmc.run(p.parse_args(argv)) == 0
    work = tmp_path / "auto.work"
    imported = HumanML3DFolder(work / "motions")
    auto = HumanML3DFolder(out)
    assert auto.info.caption_kind == "automatic" and auto.info.licence == "CMU (no restriction)"
    assert auto.info.commercial_use
    names = {c.rsplit("_", 1)[0].lstrip("M") for c in auto.ids("train")}
    assert names == {"131_01", "16_02"}
    assert not auto.has_split("test") or not auto.ids("test")
    rendered = {d.name for d in (work / "frames").iterdir() if d.is_dir()}
    assert rendered == set((work / "clips.txt").read_text().split()) == set(_all_ids(imported))


def test_wmc_refuses_a_folder_without_motions(tmp_path):
    p = argparse.ArgumentParser()
    wmc.add_arguments(p)
    (tmp_path / "empty").mkdir()
    argv = ["--motions", str(tmp_path / "empty"), "--captioner", "c", "--evaluator", "e", "--out",
            str(tmp_path / "auto"), "--threshold", "1"]
    with pytest.raises(ValueError, match="neither a HumanML3D-layout dataset nor a folder with mocap files"):
        wmc._motions_dataset(p.parse_args(argv), tmp_path / "work")


def _all_ids(folder):
    return [c for s in ("train", "val", "test") if folder.has_split(s) for c in folder.ids(s)]


def test_wmc_build_is_the_same_command():
    p = argparse.ArgumentParser()
    wmc.add_arguments(p)
    common = ["--motions", "m", "--captioner", "c", "--evaluator", "e", "--out", "o", "--threshold", "1"]
    assert vars(p.parse_args(["build", *common])) | {"action": None} == vars(p.parse_args(common))
    with pytest.raises(SystemExit):
        p.parse_args(["make", *common])
