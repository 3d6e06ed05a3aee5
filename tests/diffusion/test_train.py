"""``mdd train`` on tiny synthetic token caches: mixing and caption drop, loss goes down, exact resume, the pipeline."""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import pytest
import torch

from mdd_core import train_cmd as train
from mdd_core.data.humanml3d import Caption, DatasetInfo, DatasetWriter
from mdd_core.diffusion.data import (
    CaptionCache,
    MixedTokenData,
    load_sources,
    make_source_spec,
    parse_source,
)
from mdd_core.diffusion.denoiser import DenoiserConfig
from mdd_core.diffusion.schedule import ScheduleConfig
from mdd_core.errors import CheckpointError
from mdd_core.pipeline import MDDPipeline
from mdd_core.text.hsa import HSAConfig, HSATextEncoder
from mdd_core.training.checkpoint import latest_checkpoint, read_best, read_checkpoint, update_best
from mdd_core.vq.model import VQVAE, VQVAEConfig
from mdd_core.vq.tokenize import TokenSplit, write_cache

K = 16
T = 10
# Each caption has its own token pattern: a denoiser that reads the text can learn it in a few steps.
PATTERNS = {"a person walks forward": [0, 1, 2, 3], "a person jumps on the spot": [8, 9, 10, 11, 12, 13]}


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models run far faster on one thread, above all on a loaded machine (restored afterwards)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def tiny_vq(seed: int = 0) -> VQVAE:
    torch.manual_seed(seed)
    return VQVAE(VQVAEConfig(width=32, code_dim=16, nb_code=K, depth=1))


def write_source(root, vq, name, kind, *, n_clips=12, seed=0, lengths=(10, 16), commercial=True):
    """A dataset folder (captions, dataset.json) and its token cache; every 4th clip is in val."""
    rng = np.random.default_rng(seed)
    info = DatasetInfo(name=name, source="synthetic", caption_kind=kind,
                       licence="CC-BY-4.0" if commercial else "CC-BY-NC-4.0", commercial_use=commercial)
    writer = DatasetWriter(root / name, info, overwrite=True)
    splits = {"train": ([], [], []), "val": ([], [], [])}
    for k in range(n_clips):
        split = "val" if k % 4 == 3 else "train"
        caption = list(PATTERNS)[k % 2]
        n = int(rng.integers(*lengths))
        pattern = PATTERNS[caption]
        clip = f"{name}{k:03d}"
        writer.add(clip, rng.normal(size=(4 * n, 263)).astype(np.float32), np.zeros((4 * n, 22, 3), np.float32),
                   [Caption(caption)], split)
        ids, frames, tokens = splits[split]
        ids.append(clip)
        frames.append(4 * n)
        tokens.append(torch.tensor([pattern[i % len(pattern)] for i in range(n)]))
    writer.finish()
    write_cache(root / f"{name}_tokens", vq,
                {s: TokenSplit(ids=v[0], frames=torch.tensor(v[1]), tokens=v[2]) for s, v in splits.items()}, name)
    return root / name, root / f"{name}_tokens"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    vq = tiny_vq()
    vq.save_pretrained(root / "vq")
    cur = write_source(root, vq, "cur", "curated")
    auto = write_source(root, vq, "auto", "automatic", seed=1, commercial=False)
    DenoiserConfig(num_codes=K, num_layers=2, width=32, num_heads=4, condition_dim=32, max_positions=50,
                   num_timesteps=T).save(root / "denoiser.json")
    HSAConfig(output_dim=32).save(root / "text.json")
    ScheduleConfig(num_codes=K, num_timesteps=T, importance_min_count=1).save(root / "schedule.json")
    return {"root": root, "vq": vq, "cur": cur, "auto": auto}


@pytest.fixture(scope="module")
def encoder():
    return HSATextEncoder(HSAConfig(output_dim=32))


def make_args(work, out, *extra):
    p = argparse.ArgumentParser()
    train.add_arguments(p)
    root = work["root"]
    (d1, t1), (d2, t2) = work["cur"], work["auto"]
    return p.parse_args([
        "--vq", str(root / "vq"), "--source", f"data={d1},tokens={t1}", "--source", f"data={d2},tokens={t2},weight=0.5",
        "--out", str(out), "--denoiser-config", str(root / "denoiser.json"), "--text-config", str(root / "text.json"),
        "--schedule-config", str(root / "schedule.json"), "--batch-size", "8", "--lr", "3e-3", "--warmup", "2",
        "--log-every", "1", "--no-progress", *extra])  # fmt: skip


def make_options(work, out, *extra) -> train.MDDTrainOptions:
    return train.MDDTrainOptions.from_args(make_args(work, out, *extra))


def fake_cache(sources) -> CaptionCache:
    """Random 'hidden states' per caption (the counting tests need no backbone)."""
    captions = sorted({c for s in sources for i in s.train + s.val for c in i.captions})
    gen = torch.Generator().manual_seed(0)
    lengths = torch.tensor([3 + i for i in range(len(captions))])
    states = torch.randn(int(lengths.sum()), 2, 8, generator=gen).half()
    return CaptionCache(captions, states, torch.cat([torch.zeros(1, dtype=torch.long), lengths.cumsum(0)]))


def test_source_specs():
    spec = parse_source("data=/a,tokens=/b,weight=2,drop=0.3")
    assert (str(spec.data), str(spec.tokens), spec.weight, spec.caption_drop) == ("/a", "/b", 2.0, 0.3)
    assert parse_source("data=/a,tokens=/b").caption_drop is None
    for bad, match in (("data=/a", "needs both"), ("data=/a,tokens=/b,weight=-1", "weight"),
                       ("data=/a,tokens=/b,drop=1.5", "drop"), ("data=/a,tokens=/b,size=3", "bad or repeated"),
                       ("data=/a,tokens=/b,weight=x", "numbers")):
        with pytest.raises(ValueError, match=match):
            parse_source(bad)


def test_caption_drop_and_mixing_rates_per_source(work):
    (d1, t1), (d2, t2) = work["cur"], work["auto"]
    specs = [make_source_spec(d1, t1, 2.0), make_source_spec(d2, t2, 1.0)]
    sources = load_sources(specs, 4)
    assert [s.caption_drop for s in sources] == [0.05, 0.95]  # from dataset.json's caption_kind
    assert [s.weight for s in sources] == pytest.approx([2 / 3, 1 / 3])
    data = MixedTokenData(sources, fake_cache(sources), 32, pad_id=K + 1, max_tokens=49, seed=3)
    source, drop = [], []
    for step in range(200):
        b = data.batch(step)
        source.append(b.source)
        drop.append(b.drop)
        assert b.text_mask[b.drop].sum(dim=1).eq(1).all()  # dropped rows carry no caption states
    source, drop = torch.cat(source), torch.cat(drop)
    n = len(source)

    def near(count, total, p):  # within 4 binomial standard deviations
        return abs(count - total * p) <= 4 * (total * p * (1 - p)) ** 0.5

    assert near(int((source == 0).sum()), n, 2 / 3)
    for k, p in ((0, 0.05), (1, 0.95)):
        rows = source == k
        assert near(int(drop[rows].sum()), int(rows.sum()), p), (k, float(drop[rows].float().mean()))
    override = load_sources([make_source_spec(d1, t1, 1.0, 0.5)], 4)
    assert override[0].caption_drop == 0.5


def test_batches_depend_on_the_step_only_and_shard(work):
    sources = load_sources([make_source_spec(*work["cur"])], 4)
    data = MixedTokenData(sources, fake_cache(sources), 8, pad_id=K + 1, max_tokens=49, seed=0)
    a, b, c = data.batch(5), data.batch(5), data.batch(6)
    assert torch.equal(a.tokens, b.tokens) and torch.equal(a.text_states, b.text_states)
    assert not torch.equal(a.tokens, c.tokens) or not torch.equal(a.text_states, c.text_states)
    halves = [a.shard(r, 2) for r in range(2)]
    assert torch.equal(torch.cat([h.lengths for h in halves]), a.lengths)
    for h, rows in zip(halves, (slice(0, 4), slice(4, 8)), strict=True):
        assert torch.equal(h.tokens, a.tokens[rows, : h.tokens.shape[1]])
    valid = a.tokens != K + 1
    assert torch.equal(valid.sum(dim=1), a.lengths)  # PAD exactly past each length
    with pytest.raises(ValueError, match="divide"):
        a.shard(0, 3)


def test_token_augmentation_and_crop(tmp_path, work):
    vq = work["vq"]
    src = write_source(tmp_path, vq, "fixed", "curated", lengths=(12, 13))
    long = write_source(tmp_path, vq, "long", "curated", lengths=(60, 61))
    sources = load_sources([make_source_spec(*src)], 4)
    plain = MixedTokenData(sources, fake_cache(sources), 64, pad_id=K + 1, max_tokens=49)
    aug = MixedTokenData(sources, fake_cache(sources), 64, pad_id=K + 1, max_tokens=49, augment=True)
    assert plain.batch(0).lengths.eq(12).all()
    lengths = torch.cat([aug.batch(s).lengths for s in range(40)])
    assert set(lengths.tolist()) == {11, 12}
    shorter = int((lengths == 11).sum())
    assert abs(shorter - len(lengths) / 3) <= 4 * (len(lengths) * 2 / 9) ** 0.5
    sources = load_sources([make_source_spec(*long)], 4)
    crop = MixedTokenData(sources, fake_cache(sources), 64, pad_id=K + 1, max_tokens=49)
    lengths = torch.cat([crop.batch(s).lengths for s in range(5)])
    assert int(lengths.min()) >= 40 and int(lengths.max()) == 49


def test_training_lowers_the_validation_loss(work, encoder, tmp_path):
    trainer = train.prepare(make_options(work, tmp_path / "run", "--steps", "16", "--val-every", "0"), tmp_path / "run",
                            encoder=encoder, progress=False)
    before = trainer.validate(trainer.module)
    trainer.fit(tmp_path / "run")
    after = trainer.validate(trainer.module)
    assert after["val_loss"] < 0.95 * before["val_loss"], (before, after)
    # x0 accuracy at low noise: from chance (1/16) to most tokens right, since each caption has its pattern
    assert before["val_acc_t0-1"] < 0.2 and after["val_acc_t0-1"] > 0.4, (before, after)
    assert int(trainer.module.lt_count.sum()) == 16 * 8  # every sampled t went into the statistics


def test_resume_is_exact(work, encoder, tmp_path):
    opts = make_options(work, tmp_path / "a", "--steps", "8", "--ckpt-every", "4")
    straight = train.prepare(opts, tmp_path / "a", encoder=encoder, progress=False)
    straight.fit(tmp_path / "a")
    first = train.prepare(opts, tmp_path / "b", encoder=encoder, progress=False)
    first.fit(tmp_path / "b", stop_after=4)
    resumed = train.prepare(opts, tmp_path / "b", encoder=encoder, progress=False)
    assert (tmp_path / "b" / train.TEXT_CACHE_NAME).is_file()
    resumed.fit(tmp_path / "b", resume=True)
    a, b = straight.module.state_dict(), resumed.module.state_dict()
    assert int(a["lt_count"].min()) >= 2  # importance sampling was in use after the resume point
    for key in a:
        assert torch.equal(a[key], b[key]), key


def test_run_writes_a_pipeline_with_ema_weights_and_licences(work, tmp_path, capsys):
    out = tmp_path / "run"
    assert train.run(make_args(work, out, "--steps", "4", "--ema-decay", "0.5", "--val-every", "2")) == 0
    assert "does not allow commercial use" in capsys.readouterr().out
    index = json.loads((out / "pipeline" / "model_index.json").read_text())
    assert [(d["name"], d["licence"], d["commercial_use"]) for d in index["training_data"]] == [
        ("cur", "CC-BY-4.0", True), ("auto", "CC-BY-NC-4.0", False)]
    assert [d["caption_drop"] for d in index["training_data"]] == [0.05, 0.95]
    _, tensors, _ = read_checkpoint(latest_checkpoint(out / "checkpoints"))
    pipe = MDDPipeline.from_pretrained(out / "pipeline")
    for name, value in pipe.denoiser.state_dict().items():
        assert torch.equal(value, tensors[f"ema/denoiser.{name}"]), name
    pipe.set_progress_bar_config(disable=True)
    result = pipe("a person walks forward", frames=48, samples=2, steps=3, seed=0)
    assert result.joints.shape == (2, 48, 22, 3) and np.isfinite(result.joints).all()
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("val_acc_t0-1" in r for r in rows)


def test_select_val_loss_writes_the_pipeline_of_the_best_validated_step(work, tmp_path, capsys):
    out = tmp_path / "run"
    assert train.run(make_args(work, out, "--steps", "6", "--val-every", "2", "--select", "val_loss")) == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    val = {r["step"]: r["val_loss"] for r in rows if "val_loss" in r}
    best_step = min(val, key=val.get)
    best = json.loads((out / "best" / "best.json").read_text())
    assert best == {"metric": "val_loss", "value": pytest.approx(val[best_step]), "step": best_step}
    assert f"chosen: step {best_step}" in capsys.readouterr().out
    weights, _ = read_best(out / "best")
    pipe = MDDPipeline.from_pretrained(out / "pipeline")
    for name, value in pipe.denoiser.state_dict().items():
        assert torch.equal(value, weights[f"denoiser.{name}"]), name


def test_update_best_keeps_the_lowest_and_lets_a_resumed_step_rewrite(tmp_path):
    w = {"x": torch.zeros(2)}
    assert update_best(tmp_path / "b", 10, w, "val_loss", 0.5)
    assert not update_best(tmp_path / "b", 20, {"x": torch.ones(2)}, "val_loss", 0.6)
    assert update_best(tmp_path / "b", 30, {"x": torch.ones(2)}, "val_loss", 0.4)
    assert update_best(tmp_path / "b", 30, {"x": torch.full((2,), 2.0)}, "val_loss", 0.45)  # step 30 again
    weights, info = read_best(tmp_path / "b")
    assert info["step"] == 30 and torch.equal(weights["x"], torch.full((2,), 2.0))
    with pytest.raises(CheckpointError, match="no best weights"):
        read_best(tmp_path / "none")


def test_tokens_from_other_vq_weights_are_refused(work, encoder, tmp_path):
    other = tiny_vq(seed=5)
    other.save_pretrained(tmp_path / "other_vq")
    opts = dataclasses.replace(make_options(work, tmp_path / "run", "--steps", "1"), vq=str(tmp_path / "other_vq"))
    with pytest.raises(CheckpointError, match="other VQ-VAE weights"):
        train.prepare(opts, tmp_path / "run", encoder=encoder, progress=False)


WORKER = """
import argparse, sys
from pathlib import Path
import torch
torch.set_num_threads(1)
from mdd_core import train_cmd as train
from mdd_core.training import ddp
from mdd_core.io import save_tensors
p = argparse.ArgumentParser()
train.add_arguments(p)
args = p.parse_args(sys.argv[1:])
with ddp.session("cpu") as info:
    trainer = train.prepare(train.MDDTrainOptions.from_args(args), args.out, info, progress=False)
    trainer.fit(Path(args.out))
    save_tensors(Path(args.out) / f"rank{info.rank}.safetensors", trainer.module.state_dict())
"""


@pytest.mark.slow  # ~8 s: two torchrun-like subprocesses
def test_two_gloo_processes_agree(work, encoder, tmp_path):
    """torchrun's environment, 2 CPU processes: same weights and importance statistics on both ranks."""
    import os
    import socket
    import subprocess
    import sys
    from pathlib import Path

    from mdd_core.io import load_tensors

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = make_args(work, tmp_path / "ddp", "--steps", "4", "--ckpt-every", "4")
    # writes the run's text cache: the workers need no backbone
    train.prepare(train.MDDTrainOptions.from_args(args), args.out, encoder=encoder, progress=False)
    cli = ["--vq", args.vq, "--out", args.out, "--denoiser-config", args.denoiser_config,
           "--text-config", args.text_config, "--schedule-config", args.schedule_config, "--steps", "4",
           "--batch-size", "8", "--lr", "3e-3", "--warmup", "2", "--ckpt-every", "4", "--no-progress"]
    for spec in args.source:
        cli += ["--source", spec]
    repo = Path(__file__).resolve().parents[2]
    procs = []
    for rank in range(2):
        env = {**os.environ, "PYTHONPATH": str(repo), "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port)}
        procs.append(subprocess.Popen([sys.executable, "-c", WORKER, *cli], env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT))
    for p in procs:
        assert p.wait(120) == 0, p.stdout.read().decode()
    r0, r1 = (load_tensors(tmp_path / "ddp" / f"rank{r}.safetensors") for r in range(2))
    for key in r0:
        assert torch.equal(r0[key], r1[key]), key
    assert int(r0["lt_count"].sum()) == 4 * 8  # both ranks' timesteps went into the statistics


def test_a_rank_builds_only_its_slice_and_equals_the_shard(work):
    sources = load_sources([make_source_spec(*work["cur"])], 4)
    data = MixedTokenData(sources, fake_cache(sources), 8, pad_id=K + 1, max_tokens=49, seed=0)
    whole = data.batch(3)
    for r in range(4):
        part, expected = data.batch(3, r, 4), whole.shard(r, 4)
        for name in ("tokens", "lengths", "text_states", "text_mask", "drop", "source"):
            assert torch.equal(getattr(part, name), getattr(expected, name)), name
    with pytest.raises(ValueError, match="divide"):
        data.batch(0, 0, 3)


def test_span_rule_keeps_short_spans_as_t2m_gpt_and_counts_them(tmp_path, work):
    from mdd_core.data.humanml3d import Caption

    d, t = write_source(tmp_path, work["vq"], "spans", "curated", lengths=(12, 16))
    first = d / "texts" / "spans000.txt"  # a train clip of >= 12 tokens
    # a 1.2 s span (6 tokens at 20 fps): T2M-GPT's token dataset keeps it, "min-length" (10 tokens) drops it
    with open(first, "a", encoding="utf-8") as f:
        f.write(Caption("a short span", start=0.4, end=1.6).to_line() + "\n")
    t2m = load_sources([make_source_spec(d, t)], 4)[0]
    strict = load_sources([make_source_spec(d, t)], 4, spans="min-length")[0]
    assert len(t2m.train) == len(strict.train) + 1
    assert t2m.spans_kept == strict.spans_kept + 1 and strict.spans_dropped == t2m.spans_dropped + 1
    assert any(len(i.tokens) == 6 and i.captions == ["a short span"] for i in t2m.train)
    with pytest.raises(ValueError, match="spans="):
        load_sources([make_source_spec(d, t)], 4, spans="all")
