import json

import pytest
import torch
from vq_helpers import tiny_config, tiny_model

from mdd_core.errors import CheckpointError
from mdd_core.vq.model import PAD_TOKEN, VQVAE, VQVAEConfig


def _trained_once(seed: int = 0) -> VQVAE:
    """A tiny model whose codebook has been initialised by one training forward."""
    model = tiny_model(seed)
    model.train()(torch.randn(4, 64, 263))
    return model.eval()


def test_paper_parameter_counts_match_t2m_gpt():
    assert VQVAE(VQVAEConfig.paper()).num_parameters() == 19_436_807
    assert VQVAE(VQVAEConfig.paper(251)).num_parameters() == 19_399_931
    m = VQVAE(VQVAEConfig.paper())
    assert sum(p.numel() for p in m.encoder.parameters()) == 9_587_200
    assert m.quantizer.codebook.shape == (512, 512) and "quantizer.codebook" in m.state_dict()


def test_default_config_size():
    assert VQVAE(VQVAEConfig.default()).num_parameters() == 4_868_743


def test_dilations_are_9_3_1_in_encoder_and_decoder():
    m = VQVAE(VQVAEConfig.paper())
    enc = [b.conv1.dilation[0] for b in m.encoder.model[2][1].model]
    dec = [b.conv1.dilation[0] for b in m.decoder.model[2][0].model]
    assert enc == [9, 3, 1] and dec == [9, 3, 1]


@pytest.mark.parametrize(("frames", "tokens"), [(40, 10), (196, 49), (63, 15), (41, 10)])
def test_token_length_formula(frames, tokens):
    m = tiny_model()
    assert m.encoded_length(frames) == tokens
    assert m.encoder(torch.zeros(1, 263, frames)).shape[-1] == tokens


def test_forward_shapes():
    m = tiny_model().train()
    x_rec, commit, ppl = m(torch.randn(2, 64, 263))
    assert x_rec.shape == (2, 64, 263) and commit.ndim == 0 and ppl.ndim == 0


def test_encode_decode_batch_equals_alone():
    m = _trained_once()
    torch.manual_seed(1)
    lengths = torch.tensor([40, 64, 48])
    x = torch.randn(3, 64, 263)
    tokens = m.encode(x, lengths)
    assert tokens.shape == (3, 16)
    assert (tokens[0, 10:] == PAD_TOKEN).all() and (tokens[0, :10] >= 0).all() and (tokens[1] >= 0).all()
    out = m.decode(tokens, lengths)
    assert out.shape == (3, 64, 263) and (out[0, 40:] == 0).all()
    for i, n in enumerate(lengths.tolist()):
        alone_tokens = m.encode(x[i : i + 1, :n])
        assert torch.equal(alone_tokens[0], tokens[i, : n // 4])
        alone = m.decode(alone_tokens)
        assert torch.allclose(alone[0], out[i, :n], atol=1e-5)
    assert torch.equal(m.decode(tokens), out)  # lengths inferred from the pads


def test_encode_matches_forward_quantisation():
    m = _trained_once()
    x = torch.randn(2, 64, 263)
    x_rec, _, _ = m(x)  # eval mode: no codebook update
    assert torch.allclose(m.decode(m.encode(x)), x_rec, atol=1e-5)


def test_bad_lengths_and_tokens_are_refused():
    m = _trained_once()
    with pytest.raises(ValueError, match="multiples of 4"):
        m.encode(torch.zeros(2, 64, 263), torch.tensor([64, 42]))
    with pytest.raises(ValueError, match="not a multiple of 4"):
        m.encode(torch.zeros(1, 62, 263))
    with pytest.raises(ValueError, match=r"0\.\.31"):
        m.decode(torch.tensor([[1, 2, 99]]))
    with pytest.raises(ValueError, match="263"):
        m.encode(torch.zeros(1, 64, 251))


def test_normalisation_round_trip_and_checks():
    m = tiny_model()
    mean, std = torch.randn(263), torch.rand(263) + 0.5
    m.set_normalization(mean, std)
    x = torch.randn(5, 263)
    assert torch.allclose(m.denormalize(m.normalize(x)), x, atol=1e-5)
    with pytest.raises(ValueError, match="positive"):
        m.set_normalization(mean, torch.zeros(263))


def test_save_load_round_trip(tmp_path):
    m = _trained_once()
    m.set_normalization(torch.randn(263), torch.rand(263) + 0.5)
    m.save_pretrained(tmp_path / "vq")
    assert sorted(p.name for p in (tmp_path / "vq").iterdir()) == ["config.json", "model.safetensors"]
    loaded = VQVAE.from_pretrained(tmp_path / "vq")
    assert loaded.config == m.config
    for k, v in m.state_dict().items():
        assert torch.equal(loaded.state_dict()[k], v), k
    x = torch.randn(1, 48, 263)
    assert torch.equal(loaded.decode(loaded.encode(x)), m.decode(m.encode(x)))
    m.save_pretrained(tmp_path / "vq")  # overwriting an existing folder works
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_failed_save_leaves_the_old_folder(tmp_path, monkeypatch):
    m = tiny_model()
    m.save_pretrained(tmp_path / "vq")
    before = (tmp_path / "vq" / "model.safetensors").read_bytes()
    import mdd_core.pretrained as pretrained_mod  # the one save path every component goes through

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(pretrained_mod, "save_tensors", boom)
    with pytest.raises(OSError, match="disk full"):
        tiny_model(seed=3).save_pretrained(tmp_path / "vq")
    assert (tmp_path / "vq" / "model.safetensors").read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_missing_foreign_corrupt_and_mismatched_folders(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        VQVAE.from_pretrained(tmp_path / "nothing")
    m = tiny_model()
    m.save_pretrained(tmp_path / "vq")
    (tmp_path / "vq" / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        VQVAE.from_pretrained(tmp_path / "vq")
    m.save_pretrained(tmp_path / "vq")
    (tmp_path / "vq" / "model.safetensors").write_bytes(b"\x80\x04 pickle? no")
    with pytest.raises(CheckpointError, match="model.safetensors"):
        VQVAE.from_pretrained(tmp_path / "vq")
    m.save_pretrained(tmp_path / "vq")
    tiny_config(width=48).save(tmp_path / "vq" / "config.json")
    with pytest.raises(CheckpointError, match="shape mismatch"):
        VQVAE.from_pretrained(tmp_path / "vq")
    cfg = json.loads((tmp_path / "vq" / "config.json").read_text())
    cfg["_class_name"] = "DenoiserConfig"
    (tmp_path / "vq" / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(CheckpointError, match="DenoiserConfig"):
        VQVAE.from_pretrained(tmp_path / "vq")


def test_mpjpe_is_millimetres_for_each_skeletons_unit():
    from mdd_core.vq.validation import mpjpe_mm

    gt = torch.zeros(5, 21, 3)
    pred = gt.clone()
    pred[..., 1:, 0] = 30.0  # 30 units off on every joint but the root
    assert mpjpe_mm(pred, gt, 0.001)[0] == pytest.approx(30.0 * 20 / 21)  # KIT-ML: millimetres stay millimetres
    assert mpjpe_mm(pred / 1000.0, gt, 1.0)[0] == pytest.approx(30.0 * 20 / 21)  # HumanML3D: metres
