"""Guidance rules, fixed tokens and the sampling loop on a tiny seeded denoiser."""

from __future__ import annotations

import math

import pytest
import torch

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig
from mdd_core.diffusion.sampling import guide, initial_tokens, sample_tokens
from mdd_core.diffusion.schedule import MaskReplaceSchedule
from mdd_core.text.hsa import TextEncoding

K = 16
CFG = DenoiserConfig(num_codes=K, num_layers=2, width=32, num_heads=4, condition_dim=8, max_positions=12,
                     num_timesteps=20)


def parts(seed: int = 0):
    torch.manual_seed(seed)
    model = Denoiser(CFG).eval()
    schedule = MaskReplaceSchedule(num_codes=K, num_timesteps=20)
    gen = torch.Generator().manual_seed(seed)
    cond = TextEncoding(states=torch.randn(3, 4, 8, generator=gen), mask=torch.ones(3, 4, dtype=torch.bool))
    null = TextEncoding(states=torch.randn(1, 1, 8, generator=gen), mask=torch.ones(1, 1, dtype=torch.bool))
    return model, schedule, cond, null


def test_probability_guidance_by_hand():
    pc = torch.tensor([0.5, 0.3, 0.2]).view(1, 3, 1)
    pu = torch.tensor([0.2, 0.3, 0.5]).view(1, 3, 1)
    out = guide(pc.log(), pu.log(), 1.0).exp().view(-1)
    assert torch.allclose(out, torch.tensor([0.8, 0.3, 0.0]) / 1.1, atol=1e-6)
    assert torch.allclose(guide(pc.log(), pu.log(), 0.0).exp(), pc, atol=1e-6)  # s = 0: conditional


def test_log_guidance_is_vq_diffusions_rule():
    gen = torch.Generator().manual_seed(0)
    lc = torch.log_softmax(torch.randn(2, 5, 3, generator=gen), 1)
    lu = torch.log_softmax(torch.randn(2, 5, 3, generator=gen), 1)
    out = guide(lc, lu, 2.0, rule="log")
    assert torch.allclose(out, torch.log_softmax(3 * lc - 2 * lu, 1), atol=1e-6)
    assert torch.allclose(guide(lc, lu, 0.0, rule="log"), lc, atol=1e-6)
    with pytest.raises(ValueError, match="rule"):
        guide(lc, lu, 1.0, rule="linear")
    with pytest.raises(ValueError, match=">= 0"):
        guide(lc, lu, -1.0)


def test_guided_distributions_are_normalised_and_non_negative():
    gen = torch.Generator().manual_seed(1)
    lc = torch.log_softmax(torch.randn(4, K, 7, generator=gen) * 3, 1)
    lu = torch.log_softmax(torch.randn(4, K, 7, generator=gen) * 3, 1)
    for s in (0.5, 3.0, 10.0):
        p = guide(lc, lu, s).exp()
        assert torch.allclose(p.sum(1), torch.ones(4, 7), atol=1e-5)
        assert float(p.min()) >= 0


def test_initial_tokens():
    x = initial_tokens([3, 5], K)
    assert x.tolist() == [[K, K, K, K + 1, K + 1], [K] * 5]
    fixed = torch.zeros(2, 5, dtype=torch.long)
    fixed[1, 0], fixed[1, 4] = 7, 9
    mask = torch.zeros(2, 5, dtype=torch.bool)
    mask[1, 0] = mask[1, 4] = True
    x = initial_tokens([3, 5], K, fixed_tokens=fixed, fixed_mask=mask)
    assert x[1].tolist() == [7, K, K, K, 9]
    mask[0, 4] = True
    with pytest.raises(ValueError, match="past a sequence's length"):
        initial_tokens([3, 5], K, fixed_tokens=fixed, fixed_mask=mask)
    with pytest.raises(ValueError, match="at least one token"):
        initial_tokens([0, 5], K)


def test_sampling_is_seeded_pads_and_leaves_no_mask():
    model, schedule, cond, null = parts()
    run = lambda seed: sample_tokens(model, schedule, cond, [5, 10, 3], null=null, scale=2.0, steps=5,  # noqa: E731
                                     generator=torch.Generator().manual_seed(seed))
    a, b, c = run(0), run(0), run(1)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == (3, 10)
    assert a[0, 5:].tolist() == [K + 1] * 5 and a[2, 3:].tolist() == [K + 1] * 7
    valid = a != K + 1
    assert int(a[valid].max()) < K


def test_both_branches_and_all_samples_go_through_the_network_as_one_batch():
    model, schedule, cond, null = parts()
    batches = []
    hook = model.register_forward_hook(lambda m, args, kwargs_out: batches.append(args[0].shape[0]))
    sample_tokens(model, schedule, cond, [4, 4, 4], null=null, scale=1.5, steps=4)
    sample_tokens(model, schedule, cond, [4, 4, 4], scale=0.0, steps=3)
    hook.remove()
    assert batches == [6] * 4 + [3] * 3
    with pytest.raises(ValueError, match="null condition"):
        sample_tokens(model, schedule, cond, [4, 4, 4], scale=1.0)


def test_fixed_tokens_never_change():
    model, schedule, cond, null = parts()
    fixed = torch.zeros(3, 8, dtype=torch.long)
    mask = torch.zeros(3, 8, dtype=torch.bool)
    fixed[0, :3] = torch.tensor([1, 2, 3])  # prefix
    mask[0, :3] = True
    fixed[1, 5:] = torch.tensor([4, 5, 6])  # suffix
    mask[1, 5:] = True
    fixed[2, 2:4] = torch.tensor([7, 8])  # an in-between span
    mask[2, 2:4] = True
    seen = []
    out = sample_tokens(model, schedule, cond, [8, 8, 8], null=null, scale=1.0, steps=6, fixed_tokens=fixed,
                        fixed_mask=mask, generator=torch.Generator().manual_seed(0),
                        callback=lambda i, t, x: seen.append(x[mask].clone()))
    assert torch.equal(out[mask], fixed[mask])
    assert len(seen) == 6 and all(torch.equal(s, fixed[mask]) for s in seen)


def test_guidance_scale_changes_the_draws():
    model, schedule, cond, null = parts()
    gen = lambda: torch.Generator().manual_seed(0)  # noqa: E731
    plain = sample_tokens(model, schedule, cond, [8, 8, 8], null=null, scale=0.0, steps=4, generator=gen())
    strong = sample_tokens(model, schedule, cond, [8, 8, 8], null=null, scale=5.0, steps=4, generator=gen())
    assert not torch.equal(plain, strong)
    assert math.isfinite(float(plain.float().mean()))
