"""The denoiser: parameter counts, padding invariance, the text cache, saving."""

from __future__ import annotations

import pytest
import torch

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig, gelu2
from mdd_core.errors import CheckpointError

TINY = DenoiserConfig(num_codes=16, num_layers=2, width=32, num_heads=4, condition_dim=24, max_positions=12)


def tiny_model(seed: int = 0) -> Denoiser:
    torch.manual_seed(seed)
    return Denoiser(TINY).eval()


def inputs(seed: int = 0, batch: int = 3, n: int = 10, text_len: int = 5):
    gen = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 17, (batch, n), generator=gen)  # codes and MASK
    t = torch.randint(0, 100, (batch,), generator=gen)
    cond = torch.randn(batch, text_len, 24, generator=gen)
    mask = torch.ones(batch, text_len, dtype=torch.bool)
    return x, t, cond, mask


def test_paper_parameter_count_matches_the_authors():
    with torch.device("meta"):
        model = Denoiser(DenoiserConfig.paper())
    assert model.num_parameters() == 197_543_936
    assert sum(p.numel() for p in model.blocks[0].parameters()) == 11_571_456
    embeddings = (model.token_embedding, model.position_embedding, model.position_offset)
    assert sum(p.numel() for m in embeddings for p in m.parameters()) == 433_920
    assert model.token_embedding.num_embeddings == 514  # K codes + MASK + PAD
    head = sum(p.numel() for m in (model.head_norm, model.head) for p in m.parameters())
    assert head == 395_264


def test_output_shape_and_dependence_on_timestep_and_text():
    model = tiny_model()
    x, t, cond, mask = inputs()
    with torch.no_grad():
        out = model(x, t, cond, mask)
        assert out.shape == (3, 16, 10)
        assert not torch.allclose(out, model(x, (t + 37) % 100, cond, mask))
        assert not torch.allclose(out, model(x, t, cond + 1.0, mask))


def test_pad_positions_never_influence_valid_positions():
    model = tiny_model()
    x, t, cond, mask = inputs(n=10)
    x[0, 6:] = 17  # PAD
    x[1, 3:] = 17
    valid = x != 17
    with torch.no_grad():
        base = model(x, t, cond, mask)
        # the same sequences padded to a different total length
        longer = torch.cat([x, torch.full((3, 2), 17)], dim=1)
        out_longer = model(longer, t, cond, mask)[..., :10]
    for b in range(3):
        assert torch.allclose(base[b][:, valid[b]], out_longer[b][:, valid[b]], atol=1e-5)
    # gradients: nothing flows into the PAD embedding from valid positions
    model.zero_grad()
    out = model(x, t, cond, mask)
    out.permute(0, 2, 1)[valid].square().sum().backward()
    assert float(model.token_embedding.weight.grad[17].abs().max()) == 0.0
    assert float(model.token_embedding.weight.grad[:17].abs().max()) > 0.0


def test_text_padding_is_ignored():
    model = tiny_model()
    x, t, cond, mask = inputs(text_len=6)
    mask[0, 4:] = False
    mask[2, 1:] = False
    with torch.no_grad():
        base = model(x, t, cond, mask)
        changed = cond.clone()
        changed[0, 4:] = 100.0
        changed[2, 1:] = -50.0
        assert torch.allclose(base, model(x, t, changed, mask), atol=1e-5)
        # a text of 1 token padded to 6 equals the same text alone
        alone = model(x[2:], t[2:], cond[2:, :1], mask[2:, :1])
        assert torch.allclose(base[2:], alone, atol=1e-5)


def test_text_cache_gives_the_same_output():
    model = tiny_model()
    x, t, cond, mask = inputs()
    mask[1, 3:] = False
    with torch.no_grad():
        cache = model.precompute_text(cond, mask)
        assert torch.equal(model(x, t, text=cache), model(x, t, cond, mask))


def test_input_errors_name_the_problem():
    model = tiny_model()
    x, t, cond, mask = inputs()
    with pytest.raises(ValueError, match="condition must have shape"):
        model(x, t, cond[..., :5], mask)
    with pytest.raises(ValueError, match="at most 12"):
        model(torch.zeros(1, 13, dtype=torch.long), t[:1], cond[:1], mask[:1])
    with pytest.raises(ValueError, match="non-PAD"):
        model(torch.full((1, 4), 17), t[:1], cond[:1], mask[:1])
    with pytest.raises(ValueError, match="at least one valid token"):
        model(x, t, cond, torch.zeros_like(mask))
    with pytest.raises(ValueError, match="outside"):
        model(torch.full((1, 4), 18), t[:1], cond[:1], mask[:1])


def test_gelu2():
    x = torch.linspace(-5, 5, 101, dtype=torch.float64)
    assert torch.allclose(gelu2(x), x * torch.sigmoid(1.702 * x), atol=1e-12)


def test_save_and_load_round_trip(tmp_path):
    model = tiny_model(seed=3)
    x, t, cond, mask = inputs()
    folder = tmp_path / "denoiser"
    model.save_pretrained(folder)
    assert sorted(p.name for p in folder.iterdir()) == ["config.json", "model.safetensors"]
    loaded = Denoiser.from_pretrained(folder)
    assert loaded.config == model.config
    with torch.no_grad():
        assert torch.equal(loaded(x, t, cond, mask), model(x, t, cond, mask))
    model.save_pretrained(folder)  # overwriting an existing folder works
    with pytest.raises(CheckpointError, match="not found"):
        Denoiser.from_pretrained(tmp_path / "missing")
    other = Denoiser(DenoiserConfig(num_codes=16, num_layers=2, width=32, num_heads=4, condition_dim=24,
                                    max_positions=20))
    other.config.save(folder / "config.json")  # config that does not match the weights
    with pytest.raises(CheckpointError, match="shape mismatch"):
        Denoiser.from_pretrained(folder)
    (folder / "model.safetensors").unlink()
    with pytest.raises(CheckpointError, match="model.safetensors"):
        Denoiser.from_pretrained(folder)
