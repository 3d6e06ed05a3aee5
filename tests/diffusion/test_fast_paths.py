"""The sampling fast paths (in place, no autograd) give the same values bit for bit as the plain code."""

import torch
import torch.nn.functional as F

from mdd_core.diffusion.denoiser import Denoiser, DenoiserConfig, _key_mask
from mdd_core.diffusion.sampling import guide
from mdd_core.diffusion.schedule import LOG_CLAMP, MaskReplaceSchedule, gumbel_noise


def _case(gen, k, t_max, dtype, spread):
    b, n = 3, 11
    t = torch.randint(0, t_max, (b,), generator=gen)
    s = torch.clamp(t - 1 - torch.randint(0, 4, (b,), generator=gen), min=-1)
    log_hat = torch.log_softmax(torch.randn(b, k, n, generator=gen, dtype=dtype) * spread, 1).clamp(LOG_CLAMP, 0)
    x_t = torch.randint(0, k + 2, (b, n), generator=gen)  # codes, MASK and PAD
    return log_hat, x_t, t, s


def test_inplace_posterior_equals_the_plain_one_bit_for_bit():
    gen = torch.Generator().manual_seed(0)
    for k, t_max in ((512, 100), (16, 10), (2, 5)):
        sch = MaskReplaceSchedule(num_codes=k, num_timesteps=t_max)
        for dtype in (torch.float32, torch.float64):
            for spread in (0.5, 5.0, 40.0):  # 40: many entries near the clamp, exp(x - lb) tiny
                log_hat, x_t, t, s = _case(gen, k, t_max, dtype, spread)
                ids, _ = sch._without_pad(x_t, "x_t")
                plain = sch._q_posterior_autograd(log_hat, ids, t, s)
                assert torch.equal(sch._q_posterior_inplace(log_hat, ids, t, s), plain)
                assert torch.equal(sch.q_posterior(log_hat, x_t, t, prev_t=s), plain)


def test_posterior_with_gradients_takes_the_plain_path():
    sch = MaskReplaceSchedule(num_codes=16, num_timesteps=10)
    gen = torch.Generator().manual_seed(1)
    log_hat, x_t, t, s = _case(gen, 16, 10, torch.float64, 2.0)
    leaf = log_hat.clone().requires_grad_(True)
    out = sch.q_posterior(leaf, x_t, t, prev_t=s)
    out.exp().sum().backward()
    assert leaf.grad is not None and torch.isfinite(leaf.grad).all()
    assert torch.equal(out.detach(), sch.q_posterior(log_hat, x_t, t, prev_t=s))


def test_inplace_guidance_equals_the_plain_one():
    gen = torch.Generator().manual_seed(2)
    cond = torch.log_softmax(torch.randn(2, 32, 7, generator=gen) * 3, 1)
    unc = torch.log_softmax(torch.randn(2, 32, 7, generator=gen) * 3, 1)
    plain = guide(cond.clone().requires_grad_(True), unc, 2.5).detach()
    with torch.inference_mode():
        assert torch.equal(guide(cond, unc, 2.5), plain)


def test_inplace_gumbel_noise_equals_the_formula():
    u = torch.rand((4, 9, 5), generator=torch.Generator().manual_seed(3))
    expected = -torch.log(-torch.log(u + 1e-30) + 1e-30)
    got = gumbel_noise((4, 9, 5), generator=torch.Generator().manual_seed(3), device=torch.device("cpu"),
                       dtype=torch.float32)
    assert torch.equal(got, expected)


def test_log_x0_of_a_transposed_tensor_equals_the_plain_cast():
    sch = MaskReplaceSchedule(num_codes=64, num_timesteps=10)
    logits = torch.randn(3, 7, 64, generator=torch.Generator().manual_seed(4)).transpose(1, 2) * 10
    expected = F.log_softmax(logits.double(), dim=1).float().clamp(LOG_CLAMP, 0.0)
    assert torch.equal(sch.predict_log_x0(logits), expected)


def test_additive_mask_equals_the_bool_mask_in_attention():
    gen = torch.Generator().manual_seed(5)
    q, k, v = (torch.randn(2, 2, n, 8, generator=gen) for n in (5, 6, 6))
    mask = torch.tensor([[True] * 6, [True, True, False, False, False, False]])
    expected = F.scaled_dot_product_attention(q, k, v, attn_mask=mask[:, None, None, :])
    assert torch.equal(F.scaled_dot_product_attention(q, k, v, attn_mask=_key_mask(mask, q.dtype)), expected)


def test_inference_forward_equals_the_autograd_forward():
    torch.manual_seed(0)
    config = DenoiserConfig(num_codes=16, num_layers=2, width=32, num_heads=2, condition_dim=8, max_positions=12,
                            num_timesteps=10)
    model = Denoiser(config).eval()
    gen = torch.Generator().manual_seed(6)
    x_t = torch.randint(0, 17, (3, 12), generator=gen)
    x_t[1, 7:] = 17  # PAD: the self-attention mask is used
    cond = torch.randn(3, 5, 8, generator=gen)
    cond_mask = torch.tensor([[True] * 5, [True, True, False, False, False], [True] + [False] * 4])
    t = torch.tensor([0, 4, 9])
    with torch.enable_grad():
        plain = model(x_t, t, cond, cond_mask)
    assert plain.requires_grad
    with torch.inference_mode():
        assert torch.equal(model(x_t, t, cond, cond_mask), plain.detach())
