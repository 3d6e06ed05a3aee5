import math

import pytest
import torch

from mdd_core.vq.quantizer import QuantizeEMAReset


def _as_conv(rows: torch.Tensor, b: int) -> torch.Tensor:
    """(b*t, d) rows -> (b, d, t) as the encoder outputs them (row order: batch, then time)."""
    n, d = rows.shape
    return rows.view(b, n // b, d).permute(0, 2, 1)


def test_first_batch_initialises_codebook_from_first_rows_in_order():
    torch.manual_seed(0)
    q = QuantizeEMAReset(nb_code=8, code_dim=3).train()
    rows = torch.randn(20, 3)
    q(_as_conv(rows, 4))
    assert bool(q.initialised)
    # after the init the EMA update ran once; codes still in use hold the EMA mix, dead ones the first rows
    q2 = QuantizeEMAReset(nb_code=8, code_dim=3)
    q2._init_codebook(rows)
    assert torch.equal(q2.codebook, rows[:8])
    assert torch.equal(q2.code_count, torch.ones(8))


def test_tiling_when_the_batch_has_fewer_rows_than_codes():
    torch.manual_seed(0)
    q = QuantizeEMAReset(nb_code=10, code_dim=4)
    rows = torch.randn(4, 4)
    q._init_codebook(rows)
    # rows repeated (4 -> 12, first 10 kept) plus noise of std 0.01/sqrt(4)
    expected = rows.repeat(3, 1)[:10]
    diff = q.codebook - expected
    assert diff.abs().max() < 0.05 and diff.abs().max() > 0


def test_ema_update_and_dead_code_reset_match_the_formula():
    torch.manual_seed(0)
    q = QuantizeEMAReset(nb_code=3, code_dim=2, mu=0.9).train()
    q.codebook.copy_(torch.tensor([[0.0, 0.0], [10.0, 10.0], [-10.0, 5.0]]))
    q.code_sum.copy_(q.codebook)
    q.code_count.fill_(1.0)
    q.initialised.fill_(True)
    rows = torch.tensor([[0.1, 0.0], [0.0, 0.2], [9.0, 9.0], [0.3, 0.1]])  # code 2 unused
    x_q, commit, ppl = q(_as_conv(rows, 1))
    counts = torch.tensor([3.0, 1.0, 0.0])
    sums = torch.stack([rows[[0, 1, 3]].sum(0), rows[2], torch.zeros(2)])
    code_sum = 0.9 * torch.tensor([[0.0, 0.0], [10.0, 10.0], [-10.0, 5.0]]) + 0.1 * sums
    code_count = 0.9 * torch.ones(3) + 0.1 * counts
    assert torch.allclose(q.code_sum, code_sum) and torch.allclose(q.code_count, code_count)
    # codes 0 and 1 keep count >= 1 (1.2, 1.0): EMA mean; code 2 (0.9) is reset to candidate row 2
    assert torch.allclose(q.codebook[0], code_sum[0] / code_count[0])
    assert torch.allclose(q.codebook[1], code_sum[1] / code_count[1])
    assert torch.allclose(q.codebook[2], rows[2], atol=0.02)  # tiled (4 rows >= 3: no noise) -> row 2
    # loss and perplexity use the codes before the update
    before = torch.tensor([[0.0, 0.0], [0.0, 0.0], [10.0, 10.0], [0.0, 0.0]])
    assert math.isclose(float(commit), float(((rows - before) ** 2).mean()), rel_tol=1e-6)
    p = counts / 4
    assert math.isclose(float(ppl), math.exp(-(p * torch.log(p + 1e-7)).sum().item()), rel_tol=1e-6)


def test_straight_through_gradient_is_identity():
    torch.manual_seed(0)
    q = QuantizeEMAReset(nb_code=4, code_dim=3).train()
    x = torch.randn(2, 3, 5, requires_grad=True)
    x_q, _, _ = q(x)
    (x_q * torch.arange(30.0).view(2, 3, 5)).sum().backward()
    assert torch.equal(x.grad, torch.arange(30.0).view(2, 3, 5))
    assert not q.codebook.requires_grad


def test_eval_mode_changes_nothing():
    torch.manual_seed(0)
    q = QuantizeEMAReset(nb_code=4, code_dim=3).train()
    q(torch.randn(2, 3, 5))
    state = {k: v.clone() for k, v in q.state_dict().items()}
    q.eval()
    q(torch.randn(2, 3, 5) * 5)
    assert all(torch.equal(state[k], v) for k, v in q.state_dict().items())


def test_perplexity_of_uniform_use_is_the_number_of_codes():
    assert math.isclose(float(QuantizeEMAReset.perplexity(torch.full((16,), 5.0))), 16.0, rel_tol=1e-5)
    assert math.isclose(float(QuantizeEMAReset.perplexity(torch.tensor([7.0, 0, 0]))), 1.0, rel_tol=1e-5)


class _NoReset(QuantizeEMAReset):
    def _reset_candidates(self, x):
        return self.codebook.clone() if bool(self.initialised) else super()._reset_candidates(x)


def _usage_after_collapsed_init(cls, iters: int = 1000) -> tuple[float, int]:
    gen = torch.Generator().manual_seed(0)
    centers = torch.randn(8, 4, generator=gen) * 5
    q = cls(nb_code=16, code_dim=4).train()
    q(_as_conv(centers[0] + 0.1 * torch.randn(64, 4, generator=gen), 4))  # every code near cluster 0
    for _ in range(iters):
        labels = torch.randint(0, 8, (64,), generator=gen)
        q(_as_conv(centers[labels] + 0.1 * torch.randn(64, 4, generator=gen), 4))
    q.eval()
    _, _, ppl = q(_as_conv(centers[torch.arange(8).repeat(8)], 4))
    return float(ppl), len(torch.unique(q.quantize(centers)))


def test_dead_code_reset_keeps_codebook_usage_high():
    """Init from a batch that covers one cluster only: resets bring codes to all 8 clusters.
    (Slowly: as in the reference, a reset code keeps its old EMA sum, which fades at mu = 0.99.)"""
    ppl, clusters = _usage_after_collapsed_init(QuantizeEMAReset)
    assert ppl > 7.0 and clusters == 8
    ppl_no_reset, clusters_no_reset = _usage_after_collapsed_init(_NoReset)
    assert ppl_no_reset < 5.0 and clusters_no_reset < 8  # plain EMA (k-means) leaves clusters uncovered


def test_rejects_wrong_channel_count():
    with pytest.raises(ValueError, match="expected 3 channels"):
        QuantizeEMAReset(4, 3)(torch.zeros(1, 5, 2))
