"""The peer models (issue 18): AR (T2M-GPT-style) and masked (MoMask-style) on tiny configs and synthetic tokens."""

from __future__ import annotations

import argparse
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from test_train import PATTERNS, K, tiny_vq, write_source

from mdd_core import cli, eval_cmd
from mdd_core.evaluation.protocol import EvalItem
from mdd_core.peers.ar import ARConfig, ARTransformer
from mdd_core.peers.masked import MaskedConfig, MaskedTransformer
from mdd_core.peers.pipeline import PeerPipeline
from mdd_core.peers.sampling import masked_counts
from mdd_core.peers.train import PeerTrainConfig, PeerTrainModule, PeerTrainOptions, peer_config, prepare
from mdd_core.text.hsa import HSAConfig, HSATextEncoder

D = 32  # text width of the tiny models
TINY = dict(num_codes=K, num_layers=2, width=32, num_heads=4, condition_dim=D)


def text(model, b: int, n: int = 5, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(b, n, D, generator=gen), torch.ones(b, n, dtype=torch.bool)


@pytest.fixture(scope="module")
def encoder():
    torch.manual_seed(1)
    return HSATextEncoder(HSAConfig(output_dim=D))


def tiny_pipeline(kind: str, encoder: HSATextEncoder) -> PeerPipeline:
    vq = tiny_vq()
    vq.quantizer.codebook.copy_(torch.randn(vq.quantizer.codebook.shape, generator=torch.Generator().manual_seed(3)))
    vq.set_normalization(torch.zeros(263), torch.ones(263))
    torch.manual_seed(2)
    peer = ARTransformer(ARConfig(**TINY)) if kind == "ar" else MaskedTransformer(MaskedConfig(**TINY))
    return PeerPipeline(vq, encoder, peer, training_data=[{"name": "synthetic"}])


# -- the AR model ----------------------------------------------------------------------------------


def test_ar_logits_do_not_see_later_tokens():
    torch.manual_seed(0)
    model = ARTransformer(ARConfig(**TINY)).eval()
    cache = model.precompute_text(*text(model, 2))
    x = torch.randint(0, K, (2, 12))
    x[:, 0] = model.config.bos_id
    changed = x.clone()
    changed[:, 7] = (x[:, 7] + 1) % K
    a, b = model(x, cache), model(changed, cache)
    torch.testing.assert_close(a[:, :7], b[:, :7], rtol=0, atol=1e-6)  # positions 0..6 never see position 7
    assert (a[:, 7:] - b[:, 7:]).abs().amax() > 1e-4  # position 7 and later do


def test_ar_teacher_forcing_and_corruption():
    model = ARTransformer(ARConfig(**TINY, corruption=1.0))
    c = model.config
    tokens = torch.tensor([[1, 2, 3, c.pad_id], [4, 5, 6, 7]])
    lengths = torch.tensor([3, 4])
    inputs, targets = model.teacher_forcing(tokens, lengths)
    assert inputs.tolist() == [[c.bos_id, 1, 2, 3, c.pad_id], [c.bos_id, 4, 5, 6, 7]]
    assert targets.tolist() == [[1, 2, 3, c.end_id, -100], [4, 5, 6, 7, c.end_id]]
    gen = torch.Generator().manual_seed(0)
    big = torch.randint(0, K, (64, 40), generator=gen)
    inputs, _ = model.teacher_forcing(big, torch.full((64,), 40))
    corrupted = model.corrupt(inputs, torch.full((64,), 40), gen)
    assert (corrupted[:, 0] == c.bos_id).all()  # BOS is never replaced
    assert abs(float((corrupted[:, 1:] != inputs[:, 1:]).float().mean()) - (1 - 1 / K)) < 0.02
    model.config.corruption = 0.0
    assert torch.equal(model.corrupt(inputs, torch.full((64,), 40), gen), inputs)
    model.config.corruption = None  # tau ~ U(0, 1) per sequence: half the codes replaced on average
    share = float((model.corrupt(inputs, torch.full((64,), 40), gen)[:, 1:] != inputs[:, 1:]).float().mean())
    assert abs(share - 0.5 * (1 - 1 / K)) < 0.1, share


def test_ar_given_length_gives_exactly_that_many_tokens():
    torch.manual_seed(0)
    model = ARTransformer(ARConfig(**TINY)).eval()
    with torch.no_grad():  # make END the likeliest token everywhere: it must still never be drawn
        model.trunk.head.bias[model.config.end_id] = 20.0
    states, mask = text(model, 3)
    gen = torch.Generator().manual_seed(0)
    tokens, lengths = model.generate(states, mask, [3, 9, 5], generator=gen)
    assert tokens.shape == (3, 9) and lengths.tolist() == [3, 9, 5]
    for row, n in zip(tokens, (3, 9, 5), strict=True):
        assert (row[:n] < K).all() and (row[n:] == model.config.pad_id).all()
    tokens, lengths = model.generate(states, mask, None, generator=gen, min_tokens=4)  # predicted: END at once
    assert lengths.tolist() == [4, 4, 4]


# -- the masked model ------------------------------------------------------------------------------


@pytest.mark.parametrize("iterations", [10, 4])
def test_masked_decoding_follows_the_cosine_schedule(iterations):
    torch.manual_seed(0)
    model = MaskedTransformer(MaskedConfig(**TINY)).eval()
    states, mask = text(model, 3)
    lengths = [49, 10, 23]
    seen = []
    tokens = model.generate(states, mask, lengths, generator=torch.Generator().manual_seed(0), iterations=iterations,
                            callback=lambda t, total, ids: seen.append(ids.clone()))
    assert len(seen) == iterations
    for row, n in enumerate(lengths):
        counts = [int((ids[row] == model.config.mask_id).sum()) for ids in seen]
        expected = [math.floor(n * math.cos(math.pi / 2 * t / iterations)) for t in range(1, iterations + 1)]
        assert counts == expected == masked_counts(n, iterations)
        assert (seen[-1][row, n:] == model.config.pad_id).all()
        for before, after in zip(seen, seen[1:], strict=False):  # a decided token never changes
            decided = before[row, :n] != model.config.mask_id
            assert torch.equal(before[row, :n][decided], after[row, :n][decided])
    assert not (tokens == model.config.mask_id).any() and tokens.shape == (3, 49)


def test_masked_training_share_follows_the_cosine_schedule():
    model = MaskedTransformer(MaskedConfig(**TINY))
    gen = torch.Generator().manual_seed(0)
    lengths = torch.randint(10, 49, (2000,), generator=gen)
    tokens = torch.randint(0, K, (2000, 49), generator=gen)
    inputs, chosen = model.mask_tokens(tokens, lengths, gen)
    valid = torch.arange(49)[None] < lengths[:, None]
    assert not (chosen & ~valid).any() and (chosen.sum(1) >= 1).all()
    share = (chosen.sum(1) / lengths).mean()
    assert abs(float(share) - 2 / math.pi) < 0.02  # E[cos(pi r / 2)], r ~ U(0, 1)
    as_mask = (inputs == model.config.mask_id)[chosen].float().mean()
    kept = (inputs == tokens)[chosen].float().mean()
    assert abs(float(as_mask) - 0.8) < 0.02 and 0.1 < float(kept) < 0.1 + 0.02 + 1 / K  # BERT's 80 / 10 / 10


# -- training ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ar", "masked"])
def test_ten_steps_lower_the_loss_on_a_repeated_batch(kind):
    cfg = (ARConfig if kind == "ar" else MaskedConfig)(**TINY)
    torch.manual_seed(0)
    module = PeerTrainModule(PeerTrainConfig(kind=kind, peer=cfg.to_dict(),
                                             text_encoder=HSAConfig(output_dim=D).to_dict(), encoder_dim=8))
    gen = torch.Generator().manual_seed(0)
    tokens = torch.tensor([PATTERNS["a person walks forward"] * 3, PATTERNS["a person jumps on the spot"] * 2])
    lengths = torch.tensor([12, 12])
    states = torch.randn(2, 4, 6, 8, generator=gen)
    mask, drop = torch.ones(2, 6, dtype=torch.bool), torch.zeros(2, dtype=torch.bool)
    opt = torch.optim.AdamW(module.parameters(), lr=3e-3)
    losses = []
    for _ in range(10):
        loss, _ = module(tokens, lengths, states, mask, drop, generator=torch.Generator().manual_seed(1))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert losses[-1] < 0.7 * losses[0], losses


# -- the pipeline ------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["ar", "masked"])
def test_pipeline_gives_the_asked_frames_and_round_trips(kind, encoder, tmp_path):
    pipe = tiny_pipeline(kind, encoder)
    out = pipe(["a person walks forward", "a person jumps"], frames=[48, 60], samples=2, scale=1.0, steps=3, seed=5)
    assert out.lengths.tolist() == [48, 48, 60, 60] and out.features.shape == (4, 60, 263)
    assert out.tokens.shape == (4, 15) and (out.tokens[:2, 12:] == K + 1).all() and (out.tokens[:, :12] < K).all()
    assert np.all(out.features[:2, 48:] == 0) and out.joints.shape == (4, 60, 22, 3)
    pipe.save_pretrained(tmp_path / "peer")
    index = json.loads((tmp_path / "peer" / "model_index.json").read_text())
    assert index["_class_name"] == "PeerPipeline" and index["kind"] == kind
    assert sorted(p.name for p in (tmp_path / "peer").iterdir()) == ["model_index.json", "peer", "text_encoder",
                                                                   "vq_vae"]
    again = PeerPipeline.from_pretrained(tmp_path / "peer")
    other = again(["a person walks forward", "a person jumps"], frames=[48, 60], samples=2, scale=1.0, steps=3, seed=5)
    np.testing.assert_array_equal(out.features, other.features)
    assert torch.equal(out.tokens, other.tokens)
    assert not torch.equal(out.tokens, again(["a person walks forward", "a person jumps"], frames=[48, 60], samples=2,
                                             scale=1.0, steps=3, seed=6).tokens)


# -- the command line -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    root = tmp_path_factory.mktemp("peers")
    vq = tiny_vq()
    vq.save_pretrained(root / "vq")
    data, tokens = write_source(root, vq, "cur", "curated", n_clips=8)
    HSAConfig(output_dim=D).save(root / "text.json")
    ARConfig(**TINY).save(root / "ar.json")
    MaskedConfig(**TINY).save(root / "masked.json")
    return {"root": root, "source": f"data={data},tokens={tokens}"}


def argv(work, kind, out, *extra):
    root = work["root"]
    return ["train-peer", "--kind", kind, "--vq", str(root / "vq"), "--source", work["source"], "--out", str(out),
            "--peer-config", str(root / f"{kind}.json"), "--text-config", str(root / "text.json"), "--steps", "3",
            "--batch-size", "4", "--warmup", "1", "--val-every", "2", "--ckpt-every", "3", "--log-every", "1",
            "--device", "cpu", "--no-progress", *extra]


@pytest.mark.parametrize("bad", [("--steps", "0"), ("--batch-size", "0"), ("--lr", "-1"), ("--caption-drop", "2"),
                                 ("--source", "data=/nowhere"), ("--peer-config", "/nowhere.json")])
def test_train_peer_bad_flags_exit_2(work, tmp_path, capsys, bad):
    args = argv(work, "ar", tmp_path / "run")
    if bad[0] == "--source":
        args[args.index("--source") + 1] = bad[1]
    else:
        args += list(bad)
    assert cli.main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mdd train-peer: error:"), err


def test_train_peer_unknown_kind_exits_2(work, tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv(work, "gpt", tmp_path / "run"))
    assert exc.value.code == 2


def test_train_peer_end_to_end_and_eval_rows(work, tmp_path, encoder, monkeypatch):
    out = tmp_path / "ar"
    assert cli.main(argv(work, "ar", out)) == 0
    assert (out / "pipeline" / "model_index.json").is_file() and (out / "text_cache.safetensors").is_file()
    lines = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert any("val_loss" in x for x in lines)
    ar = PeerPipeline.from_pretrained(out / "pipeline")
    assert ar.kind == "ar" and ar.training_data[0]["name"] == "cur"
    # the masked run through prepare (the same code path as the command), its caption drop MoMask's 10 %
    opts = PeerTrainOptions(kind="masked", vq=str(work["root"] / "vq"), sources=(work["source"],),
                            peer_config=str(work["root"] / "masked.json"), text_config=str(work["root"] / "text.json"),
                            steps=2, batch_size=4, warmup=1, val_items=0, ckpt_every=2, log_every=1)
    trainer = prepare(opts, tmp_path / "masked", encoder=encoder, progress=False)
    assert [s.caption_drop for s in trainer.sources] == [0.1]
    trainer.fit(tmp_path / "masked")
    pipe = trainer.pipeline()
    trained = {**{f"head.{k}": v for k, v in pipe.text_encoder.head.state_dict().items()},
               **{f"peer.{k}": v for k, v in pipe.peer.state_dict().items()}}
    assert all(torch.equal(trained[k], v) for k, v in trainer.module.state_dict().items())  # the trained weights
    pipe.save_pretrained(tmp_path / "masked" / "pipeline")

    p = argparse.ArgumentParser()
    eval_cmd.add_arguments(p)
    (tmp_path / "ds").mkdir()
    (tmp_path / "ev").mkdir()
    args = p.parse_args(["--dataset", str(tmp_path / "ds"), "--evaluator", str(tmp_path / "ev"), "--rows", "real,vq",
                         "--peer", str(out / "pipeline"), "--peer", str(tmp_path / "masked" / "pipeline"),
                         "--peer-iterations", "3", "--peer-scale", "2"])
    rows, _ = eval_cmd.check_arguments(args)
    folder = SimpleNamespace(info=SimpleNamespace(skeleton="t2m"), root=tmp_path / "ds")
    sources = eval_cmd.build_sources(args, rows, None, folder, "cpu")
    assert [s.name for s in sources] == ["Real motion", "VQ-VAE (reconstruction)", "AR peer (T2M-GPT-style) [pipeline]",
                                         "Masked peer (MoMask-style, 3 iterations, s = 2) [pipeline]"]
    items = [EvalItem(0, "a", "a person walks forward", (), 36, 0), EvalItem(1, "b", "a person jumps", (), 52, 0)]
    for source in sources[2:]:
        made = source.generate(items, 2, 7)
        assert [m.shape for m in made] == [(36, 263)] * 2 + [(52, 263)] * 2 and source.stochastic
    bad = p.parse_args(["--dataset", str(tmp_path / "ds"), "--evaluator", str(tmp_path / "ev"), "--rows", "real",
                        "--peer", str(tmp_path / "ds")])
    with pytest.raises(Exception, match="not a peer pipeline"):
        eval_cmd.check_arguments(bad)


def test_flag_defaults_are_the_options_defaults():
    p = argparse.ArgumentParser()
    from mdd_core.peers import train

    train.add_arguments(p)
    args = p.parse_args(["--kind", "masked", "--vq", "V", "--source", "S", "--out", "O"])
    assert PeerTrainOptions.from_args(args) == PeerTrainOptions(kind="masked", vq="V", sources=("S",))


def test_stopped_and_resumed_run_ends_with_the_same_weights(work, tmp_path):
    assert cli.main(argv(work, "ar", tmp_path / "whole")) == 0
    assert cli.main(argv(work, "ar", tmp_path / "parts", "--stop-after", "1")) == 0
    assert not (tmp_path / "parts" / "pipeline").exists()
    assert cli.main(argv(work, "ar", tmp_path / "parts", "--resume")) == 0
    a, b = (PeerPipeline.from_pretrained(tmp_path / run / "pipeline") for run in ("whole", "parts"))
    for x, y in zip(a.peer.state_dict().values(), b.peer.state_dict().values(), strict=True):
        assert torch.equal(x, y)
    assert torch.equal(a.text_encoder.head.layer_logits, b.text_encoder.head.layer_logits)


@pytest.mark.parametrize("kind", ["ar", "masked"])
def test_default_peer_has_the_default_denoiser_shape(kind):
    from mdd_core.diffusion.denoiser import DenoiserConfig

    d, cfg = DenoiserConfig.default(), peer_config(kind, "default", 512, 192)
    assert (cfg.num_layers, cfg.width, cfg.num_heads, cfg.mlp_ratio) == (d.num_layers, d.width, d.num_heads,
                                                                         d.mlp_ratio)
    assert cfg.max_tokens == (49 if kind == "ar" else 50)  # >= 196 frames (the AR peer's 50 positions hold BOS)


def test_ar_pipeline_predicts_the_length_without_frames(encoder):
    pipe = tiny_pipeline("ar", encoder)
    out = pipe("a person walks forward", samples=3, seed=0)
    assert all(pipe.min_frames <= n <= pipe.max_frames and n % 4 == 0 for n in out.lengths)
    assert out.features.shape[1] == max(out.lengths)
    with pytest.raises(ValueError, match="frames and seconds"):
        tiny_pipeline("masked", encoder)("a person walks forward", seed=0)
