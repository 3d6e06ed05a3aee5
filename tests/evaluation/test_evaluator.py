"""Guo et al.'s evaluator: sizes, the official checkpoint layout, our folder format, batch order."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.nn.utils.rnn import pack_padded_sequence

from mdd_core.errors import CheckpointError
from mdd_core.evaluation.evaluator import EvaluatorConfig, MotionTextEvaluator, MovementConvDecoder


@pytest.fixture(scope="module")
def model() -> MotionTextEvaluator:
    torch.manual_seed(0)
    m = MotionTextEvaluator(EvaluatorConfig.t2m())
    g = torch.Generator().manual_seed(1)
    m.set_normalisation(torch.randn(263, generator=g), torch.rand(263, generator=g) + 0.5)
    return m.eval()


@pytest.fixture(scope="module")
def batch():
    g = torch.Generator().manual_seed(2)
    words = torch.randn(3, 22, 300, generator=g)
    pos = torch.nn.functional.one_hot(torch.randint(0, 15, (3, 22), generator=g), 15).float()
    cap_lens = torch.tensor([7, 22, 12])  # deliberately not sorted
    motions = torch.randn(3, 48, 263, generator=g)
    m_lens = torch.tensor([40, 48, 44])
    for i, n in enumerate(m_lens):
        motions[i, n:] = 0  # the reference zero-pads
    return words, pos, cap_lens, motions, m_lens


def _count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts_match_reference(model):
    assert _count(model.movement_encoder) == 1_842_688
    assert _count(model.text_encoder) == 4_100_288
    assert _count(model.motion_encoder) == 15_747_584
    assert model.num_parameters() == 21_690_560
    kit = MotionTextEvaluator(EvaluatorConfig.kit())
    assert _count(kit.movement_encoder) == 1_818_112
    assert kit.num_parameters() == 21_665_984


def test_decoder_restores_the_frame_count():
    dec = MovementConvDecoder(512, 512, 263)
    assert dec(torch.zeros(2, 10, 512)).shape == (2, 40, 263)


def test_state_dict_keys_follow_guos_modules(model):
    # The names of text-to-motion/networks/modules.py, so finest.tar loads key for key.
    gru = [f"gru.{k}_l0{s}" for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh") for s in ("", "_reverse")]
    head = [f"output_net.{i}.{p}" for i in (0, 1, 3) for p in ("weight", "bias")]
    assert set(model.movement_encoder.state_dict()) == {f"{m}.{p}" for m in ("main.0", "main.3", "out_net")
                                                        for p in ("weight", "bias")}
    assert set(model.text_encoder.state_dict()) == {"pos_emb.weight", "pos_emb.bias", "input_emb.weight",
                                                    "input_emb.bias", "hidden", *gru, *head}
    assert set(model.motion_encoder.state_dict()) == {"input_emb.weight", "input_emb.bias", "hidden", *gru, *head}


def test_movement_encoder_drops_contacts_and_quarters_time(model, batch):
    *_, motions, _ = batch
    assert model.movement_encoder(motions[..., :259]).shape == (3, 12, 512)
    with torch.no_grad():
        a = model.encode_motion(motions, torch.tensor([40, 48, 44]))
        changed = motions.clone()
        changed[..., 259:] = 5.0  # foot contacts are not seen
        b = model.encode_motion(changed, torch.tensor([40, 48, 44]))
    torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_embeddings_come_back_in_the_callers_order(model, batch):
    words, pos, cap_lens, motions, m_lens = batch
    t = model.embed_text(words, pos, cap_lens)
    m = model.embed_motion(motions, m_lens)
    assert t.shape == (3, 512) and m.shape == (3, 512)
    perm = torch.tensor([2, 0, 1])
    torch.testing.assert_close(model.embed_text(words[perm], pos[perm], cap_lens[perm]), t[perm])
    torch.testing.assert_close(model.embed_motion(motions[perm], m_lens[perm]), m[perm])
    # The same as the reference's way: sort by length, pack with enforce_sorted=True.
    order = torch.argsort(cap_lens, descending=True)
    enc = model.text_encoder
    with torch.no_grad():
        x = enc.input_emb(words[order] + enc.pos_emb(pos[order]))
        packed = pack_padded_sequence(x, cap_lens[order], batch_first=True)
        _, h = enc.gru(packed, enc.hidden.repeat(1, 3, 1))
        ref = enc.output_net(torch.cat([h[0], h[1]], dim=-1))
    torch.testing.assert_close(t[order], ref)


def test_text_padding_past_the_length_is_ignored(model, batch):
    words, pos, cap_lens, *_ = batch
    noisy = words.clone()
    noisy[0, 7:] = 100.0
    torch.testing.assert_close(model.embed_text(noisy, pos, cap_lens), model.embed_text(words, pos, cap_lens))


def test_inputs_are_validated(model, batch):
    words, pos, cap_lens, motions, m_lens = batch
    with pytest.raises(ValueError, match="cap_lens"):
        model.embed_text(words, pos, torch.tensor([7, 23, 12]))
    with pytest.raises(ValueError, match="motions_normalised"):
        model.embed_motion(motions[..., :251], m_lens)
    with pytest.raises(ValueError, match="m_lens"):
        model.embed_motion(motions, torch.tensor([2, 48, 44]))


def _write_official(root, model, *, text_state=None):
    ckpt_dir = root / "t2m" / "text_mot_match" / "model"
    ckpt_dir.mkdir(parents=True)
    torch.save({
        "text_encoder": text_state if text_state is not None else model.text_encoder.state_dict(),
        "motion_encoder": model.motion_encoder.state_dict(),
        "movement_encoder": model.movement_encoder.state_dict(),
        "opt_text_encoder": {}, "opt_motion_encoder": {}, "epoch": 3, "iter": 1200,
    }, ckpt_dir / "finest.tar")
    meta = root / "t2m" / "Comp_v6_KLD01" / "meta"
    meta.mkdir(parents=True)
    np.save(meta / "mean.npy", model.mean.numpy())
    np.save(meta / "std.npy", model.std.numpy())
    return ckpt_dir / "finest.tar", meta


def test_official_checkpoint_loads_with_same_outputs(model, batch, tmp_path):
    words, pos, cap_lens, motions, m_lens = batch
    path, meta = _write_official(tmp_path, model)
    loaded = MotionTextEvaluator.from_official(tmp_path / "t2m", meta_dir=meta)
    assert loaded.config == EvaluatorConfig.t2m()
    torch.testing.assert_close(loaded.embed_text(words, pos, cap_lens), model.embed_text(words, pos, cap_lens))
    torch.testing.assert_close(loaded.embed_motion(motions, m_lens), model.embed_motion(motions, m_lens))
    torch.testing.assert_close(loaded.normalise(torch.ones(263)), model.normalise(torch.ones(263)))
    with pytest.raises(CheckpointError, match="pass meta_dir"):
        MotionTextEvaluator.from_official(path)


def test_official_checkpoint_shape_mismatch_names_the_file(model, tmp_path):
    state = dict(model.text_encoder.state_dict())
    state["pos_emb.weight"] = torch.zeros(300, 14)
    path, meta = _write_official(tmp_path, model, text_state=state)
    with pytest.raises(CheckpointError, match=r"finest\.tar \[text_encoder\].*pos_emb\.weight"):
        MotionTextEvaluator.from_official(path, meta_dir=meta)


def test_official_meta_must_be_plain_arrays(model, tmp_path):
    path, meta = _write_official(tmp_path, model)
    np.save(meta / "std.npy", np.ones(251, dtype=np.float32))
    with pytest.raises(CheckpointError, match=r"std\.npy.*\(263,\)"):
        MotionTextEvaluator.from_official(path, meta_dir=meta)
    np.save(meta / "std.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(CheckpointError, match=r"std\.npy: not a plain"):
        MotionTextEvaluator.from_official(path, meta_dir=meta)


@pytest.fixture(scope="module")
def tiny():
    # Our folder format stores the sizes, so the round trips run on a small evaluator.
    torch.manual_seed(3)
    config = EvaluatorConfig(dim_word=16, dim_text_hidden=8, dim_motion_hidden=16, dim_coemb_hidden=8,
                             dim_movement_enc_hidden=8, dim_movement_latent=8)
    m = MotionTextEvaluator(config)
    m.set_normalisation(torch.linspace(-1, 1, 263), torch.linspace(0.5, 2, 263))
    g = torch.Generator().manual_seed(4)
    inputs = (torch.randn(2, 22, 16, generator=g), torch.eye(15)[torch.randint(0, 15, (2, 22), generator=g)],
              torch.tensor([5, 9]), torch.randn(2, 40, 263, generator=g), torch.tensor([40, 36]))
    return m.eval(), inputs


def test_save_pretrained_round_trip(tiny, tmp_path):
    model, (words, pos, cap_lens, motions, m_lens) = tiny
    folder = tmp_path / "evaluator"
    model.save_pretrained(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors", "normalisation.safetensors"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporaries left
    model.save_pretrained(folder)  # overwriting an existing folder works too
    loaded = MotionTextEvaluator.from_pretrained(folder)
    assert loaded.config == model.config
    torch.testing.assert_close(loaded.embed_text(words, pos, cap_lens), model.embed_text(words, pos, cap_lens))
    torch.testing.assert_close(loaded.embed_motion(motions, m_lens), model.embed_motion(motions, m_lens))
    torch.testing.assert_close(loaded.std, model.std)


def test_from_pretrained_shape_mismatch_names_the_file(tiny, tmp_path):
    from safetensors.torch import load_file, save_file

    model, _ = tiny
    folder = tmp_path / "evaluator"
    model.save_pretrained(folder)
    weights = load_file(str(folder / "model.safetensors"))
    weights["motion_encoder.input_emb.weight"] = torch.zeros(16, 9)
    save_file(weights, str(folder / "model.safetensors"))
    with pytest.raises(CheckpointError, match=r"model\.safetensors.*motion_encoder\.input_emb\.weight"):
        MotionTextEvaluator.from_pretrained(folder)


def test_convert_command_writes_the_official_evaluator_as_a_folder(model, batch, tmp_path):
    from mdd_core.cli import main

    words, pos, cap_lens, motions, m_lens = batch
    path, meta = _write_official(tmp_path, model)
    out = tmp_path / "evaluator"
    assert main(["convert", "guo-evaluator", str(path), "--meta", str(meta), "--out", str(out)]) == 0
    loaded = MotionTextEvaluator.from_pretrained(out)
    torch.testing.assert_close(loaded.embed_motion(motions, m_lens), model.embed_motion(motions, m_lens))
