import pytest
import torch
import torch.nn.functional as F

from mdd_core.vq.losses import joints_from_dim, vq_loss


def test_joint_count_from_width():
    assert joints_from_dim(263) == 22 and joints_from_dim(251) == 21
    with pytest.raises(ValueError, match="12"):
        joints_from_dim(100)


def test_total_is_rec_plus_weighted_commit_plus_positions():
    torch.manual_seed(0)
    x, x_rec = torch.randn(2, 8, 263), torch.randn(2, 8, 263)
    commit = torch.tensor(0.7)
    loss, parts = vq_loss(x_rec, x, commit)
    rec = F.smooth_l1_loss(x_rec, x)
    pos = F.smooth_l1_loss(x_rec[..., 4:67], x[..., 4:67])
    assert torch.allclose(loss, rec + 0.02 * commit + 0.5 * pos)
    assert torch.allclose(parts["positions"], pos) and torch.allclose(parts["rec"], rec)


@pytest.mark.parametrize(("dim", "end"), [(263, 67), (251, 64)])
def test_positions_term_covers_ric_dims_only(dim, end):
    x = torch.zeros(1, 4, dim)
    for d, inside in [(4, True), (end - 1, True), (end, False), (3, False), (dim - 1, False)]:
        x_rec = x.clone()
        x_rec[..., d] = 1.0
        _, parts = vq_loss(x_rec, x, torch.tensor(0.0))
        assert (float(parts["positions"]) > 0) == inside, d
