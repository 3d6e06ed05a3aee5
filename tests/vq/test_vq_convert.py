"""``mdd convert t2m-gpt-vq``: a checkpoint saved by a re-creation of T2M-GPT's VQ-VAE gives identical tokens.

The re-creation below is written from REFERENCE §2.1-§2.2 (module names, shapes, dilations 9, 3, 1,
``{'net': state_dict}`` with the ``vqvae.`` prefix, the codebook a buffer, T2M-GPT's nearest-code
formula), independently of ``mdd_core.vq.model``.
"""

from __future__ import annotations

import argparse

import numpy as np
import pytest
import torch
from torch import nn

from mdd_core.cli import main
from mdd_core.errors import CheckpointError
from mdd_core.vq.convert import from_t2m_gpt
from mdd_core.vq.model import VQVAE

# -- the re-creation ---------------------------------------------------------------------------------


class _Block(nn.Module):  # pre-activation residual unit: x + conv1x1(relu(conv3_d(relu(x))))
    def __init__(self, w: int, d: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.Identity(), nn.Identity()
        self.activation1, self.activation2 = nn.ReLU(), nn.ReLU()
        self.conv1 = nn.Conv1d(w, w, 3, padding=d, dilation=d)
        self.conv2 = nn.Conv1d(w, w, 1)

    def forward(self, x):
        return x + self.conv2(self.activation2(self.conv1(self.activation1(x))))


class _Res(nn.Module):
    def __init__(self, w: int) -> None:
        super().__init__()
        self.model = nn.Sequential(*[_Block(w, d) for d in (9, 3, 1)])

    def forward(self, x):
        return self.model(x)


class _Enc(nn.Module):
    def __init__(self, dim: int, w: int) -> None:
        super().__init__()
        down = [nn.Sequential(nn.Conv1d(w, w, 4, 2, 1), _Res(w)) for _ in range(2)]
        self.model = nn.Sequential(nn.Conv1d(dim, w, 3, 1, 1), nn.ReLU(), *down, nn.Conv1d(w, w, 3, 1, 1))

    def forward(self, x):
        return self.model(x)


class _Dec(nn.Module):
    def __init__(self, dim: int, w: int) -> None:
        super().__init__()
        up = [nn.Sequential(_Res(w), nn.Upsample(scale_factor=2), nn.Conv1d(w, w, 3, 1, 1)) for _ in range(2)]
        self.model = nn.Sequential(nn.Conv1d(w, w, 3, 1, 1), nn.ReLU(), *up, nn.Conv1d(w, w, 3, 1, 1), nn.ReLU(),
                                   nn.Conv1d(w, dim, 3, 1, 1))

    def forward(self, x):
        return self.model(x)


class _Quant(nn.Module):
    def __init__(self, k: int, w: int) -> None:
        super().__init__()
        self.register_buffer("codebook", torch.zeros(k, w))

    def nearest(self, x):  # ||x||^2 - 2 x.c + ||c||^2
        d = (x**2).sum(-1, keepdim=True) - 2 * x @ self.codebook.T + (self.codebook**2).sum(-1)[None]
        return d.argmin(-1)


class _Inner(nn.Module):
    def __init__(self, dim: int, w: int, k: int) -> None:
        super().__init__()
        self.encoder, self.decoder, self.quantizer = _Enc(dim, w), _Dec(dim, w), _Quant(k, w)


class HumanVQVAE(nn.Module):
    def __init__(self, dim: int = 263, w: int = 512, k: int = 512) -> None:
        super().__init__()
        self.vqvae = _Inner(dim, w, k)

    @torch.no_grad()
    def encode(self, x):  # (1, T, D) normalised -> (1, T/4)
        z = self.vqvae.encoder(x.permute(0, 2, 1)).permute(0, 2, 1)
        return self.vqvae.quantizer.nearest(z.reshape(-1, z.shape[-1])).view(1, -1)

    @torch.no_grad()
    def decode(self, idx):  # (1, N) -> (1, 4N, D)
        z = nn.functional.embedding(idx, self.vqvae.quantizer.codebook).permute(0, 2, 1)
        return self.vqvae.decoder(z).permute(0, 2, 1)


def _reference(dim: int, w: int, k: int, seed: int = 0) -> HumanVQVAE:
    torch.manual_seed(seed)
    ref = HumanVQVAE(dim, w, k).eval()
    with torch.no_grad():  # codes from real encoder outputs, so that the nearest code varies
        z = ref.vqvae.encoder(torch.randn(4, dim, 4 * k // 4)).permute(0, 2, 1).reshape(-1, w)
        ref.vqvae.quantizer.codebook.copy_(z[torch.randperm(len(z))[:k]])
    return ref


def _save(ref: HumanVQVAE, tmp_path, dim: int):
    path = tmp_path / "net_last.pth"
    torch.save({"net": ref.state_dict()}, path)
    meta = tmp_path / "meta"
    meta.mkdir()
    rng = np.random.default_rng(0)
    np.save(meta / "mean.npy", rng.normal(size=dim).astype(np.float32))
    np.save(meta / "std.npy", rng.uniform(0.5, 2.0, size=dim).astype(np.float32))
    return path, meta


# -- tests ---------------------------------------------------------------------------------------------


def test_paper_checkpoint_converts_to_identical_tokens(tmp_path):
    ref = _reference(263, 512, 512)
    assert len(ref.state_dict()) == 67  # REFERENCE §2.3
    path, meta = _save(ref, tmp_path, 263)
    out = tmp_path / "vq"
    assert main(["convert", "t2m-gpt-vq", str(path), "--meta", str(meta), "--out", str(out)]) == 0
    model = VQVAE.from_pretrained(out)
    c = model.config
    assert (c.input_dim, c.width, c.code_dim, c.nb_code, c.depth, c.down_t) == (263, 512, 512, 512, 3, 2)
    assert model.num_parameters() == 19_436_807
    assert torch.equal(model.mean, torch.from_numpy(np.load(meta / "mean.npy")))
    assert torch.equal(model.std, torch.from_numpy(np.load(meta / "std.npy")))
    q = model.quantizer
    assert bool(q.initialised) and torch.equal(q.code_sum, q.codebook) and torch.equal(q.code_count, torch.ones(512))
    torch.manual_seed(1)
    for frames in (40, 64, 196):
        x = torch.randn(1, frames, 263)
        tokens = model.encode(x)
        expected = ref.encode(x)
        assert torch.equal(tokens, expected)
        assert len(torch.unique(tokens)) > 1
        torch.testing.assert_close(model.decode(tokens), ref.decode(expected), rtol=1e-4, atol=1e-4)


def test_kit_width_is_read_from_the_weights(tmp_path):
    ref = _reference(251, 32, 16)
    path, meta = _save(ref, tmp_path, 251)
    model = from_t2m_gpt(path, meta)
    assert (model.config.input_dim, model.config.width, model.config.nb_code) == (251, 32, 16)
    x = torch.randn(2, 48, 251)
    assert torch.equal(model.encode(x)[1:], ref.encode(x[1:]))


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    ref = _reference(263, 32, 16)
    path, meta = _save(ref, tmp_path, 263)
    (tmp_path / "exists").mkdir()
    assert main(["convert", "t2m-gpt-vq", str(path), "--meta", str(meta), "--out", str(tmp_path / "exists")]) == 2
    assert "already exists" in capsys.readouterr().err

    torch.save({"net": {"something.else": torch.zeros(1)}}, tmp_path / "other.pth")
    with pytest.raises(CheckpointError, match="not a T2M-GPT VQ"):
        from_t2m_gpt(tmp_path / "other.pth", meta)

    state = {k: v for k, v in ref.state_dict().items() if "decoder.model.6" not in k}
    torch.save({"net": state}, tmp_path / "cut.pth")
    with pytest.raises(CheckpointError, match="do not map onto VQVAE"):
        from_t2m_gpt(tmp_path / "cut.pth", meta)

    # anything that needs pickle's code loading (here a stdlib class) is refused by weights_only
    torch.save({"net": argparse.Namespace(a=1)}, tmp_path / "pickle.pth")
    with pytest.raises(CheckpointError, match="weights_only=True"):
        from_t2m_gpt(tmp_path / "pickle.pth", meta)

    np.save(meta / "std.npy", np.ones(251, np.float32))
    with pytest.raises(CheckpointError, match=r"std.npy: expected a float array of shape \(263,\)"):
        from_t2m_gpt(path, meta)
    out = tmp_path / "new"
    assert main(["convert", "t2m-gpt-vq", str(path), "--meta", str(meta), "--out", str(out)]) == 2
    assert not out.exists()
