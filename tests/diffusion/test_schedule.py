"""Mask-and-replace schedule against brute force (float64, tiny K and T) and against diffusers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from scipy.stats import chisquare

from mdd_core.diffusion.importance import TimestepSampler
from mdd_core.diffusion.schedule import MaskReplaceSchedule, ScheduleConfig, log_onehot
from mdd_core.errors import CheckpointError

K, T = 4, 5
# A schedule with visible replacement (the default alpha1 has a replace mass of only 1e-6).
TINY = ScheduleConfig(num_codes=K, num_timesteps=T, keep_start=0.9, keep_end=0.05, mask_start=0.05, mask_end=0.7)


def raw_one_step(cfg: ScheduleConfig) -> list[np.ndarray]:
    """One-step matrices Q_t[i, j] = q(x_t = i | x_{t-1} = j) straight from VQ-Diffusion's formulas."""
    k, n = cfg.num_codes, cfg.num_timesteps
    steps = np.arange(n) / (n - 1)
    keep = cfg.keep_start + steps * (cfg.keep_end - cfg.keep_start)
    mask = cfg.mask_start + steps * (cfg.mask_end - cfg.mask_start)
    keep_prev = np.concatenate(([1.0], keep[:-1]))
    mask_prev = np.concatenate(([0.0], mask[:-1]))
    at = keep / keep_prev
    ct = 1 - (1 - mask) / (1 - mask_prev)
    bt = (1 - at - ct) / k
    mats = []
    for a, b, c in zip(at, bt, ct, strict=True):
        q = np.zeros((k + 1, k + 1))
        q[:k, :k] = b + a * np.eye(k)
        q[k, :k] = c
        q[k, k] = 1.0
        mats.append(q)
    return mats


def path_joint(cfg: ScheduleConfig, prior: np.ndarray) -> np.ndarray:
    """P[x_{-1}, x_0, ..., x_{T-1}] by enumerating every path of the chain (no matrix products)."""
    mats = raw_one_step(cfg)
    c = cfg.num_codes + 1
    joint = np.zeros((c,) * (cfg.num_timesteps + 1))
    for path in itertools.product(range(c), repeat=cfg.num_timesteps + 1):
        p = prior[path[0]] if path[0] < cfg.num_codes else 0.0
        for step in range(cfg.num_timesteps):
            p *= mats[step][path[step + 1], path[step]]
        joint[path] = p
    return joint


def marginal(joint: np.ndarray, keep_axes: tuple[int, ...]) -> np.ndarray:
    drop = tuple(a for a in range(joint.ndim) if a not in keep_axes)
    return joint.sum(axis=drop)


@pytest.fixture(scope="module")
def tiny() -> MaskReplaceSchedule:
    return MaskReplaceSchedule(TINY)


@pytest.fixture(scope="module")
def joint() -> np.ndarray:
    prior = np.array([0.1, 0.2, 0.3, 0.4])
    return path_joint(TINY, prior)


def random_log_dist(gen: torch.Generator, shape: tuple[int, ...]) -> torch.Tensor:
    return torch.log_softmax(torch.randn(shape, generator=gen, dtype=torch.float64) * 2, dim=1)


def test_reference_values_of_alpha1():
    s = MaskReplaceSchedule(num_codes=512)
    assert s.log_at.exp()[[0, 1, 98, 99]].tolist() == pytest.approx([0.99999, 0.98989908, 0.50022266, 0.00089022],
                                                                     rel=1e-5)
    assert s.log_ct.exp()[[0, 1, 98, 99]].tolist() == pytest.approx([9e-6, 0.01010091, 0.49975262, 0.99901096],
                                                                     rel=1e-5)
    assert torch.allclose(s.log_cumprod_bt.exp().double(), torch.full((100,), 1e-6 / 512, dtype=torch.float64),
                          rtol=1e-5)


def test_one_step_matrices_match_formula_and_product_gives_cumulative(tiny):
    mats = raw_one_step(TINY)
    cumulative = np.eye(K + 1)
    for t in range(T):
        assert np.allclose(tiny.transition_matrix(t).numpy(), mats[t], atol=1e-14)
        cumulative = mats[t] @ cumulative
        assert np.allclose(tiny.transition_matrix(t, s=-1).numpy(), cumulative, atol=1e-14)
        for s in range(-1, t):  # any span is the product of its one-step matrices
            span = np.eye(K + 1)
            for u in range(s + 1, t + 1):
                span = mats[u] @ span
            assert np.allclose(tiny.transition_matrix(t, s=s).numpy(), span, atol=1e-14)


def test_q_pred_equals_matrix_times_distribution(tiny):
    gen = torch.Generator().manual_seed(0)
    log_x = random_log_dist(gen, (3, K + 1, 7))
    cumulative = np.eye(K + 1)
    for t, q in enumerate(raw_one_step(TINY)):
        cumulative = q @ cumulative
        expected = np.einsum("ij,bjn->bin", cumulative, log_x.exp().numpy())
        assert np.allclose(tiny.q_pred(log_x, t).exp().numpy(), expected, atol=1e-12)
        expected_one = np.einsum("ij,bjn->bin", q, log_x.exp().numpy())
        assert np.allclose(tiny.q_pred_one_timestep(log_x, t).exp().numpy(), expected_one, atol=1e-12)
    assert torch.allclose(tiny.q_pred(log_x, -1), log_x)  # t = -1 is the identity


def test_marginals_match_path_enumeration(tiny, joint):
    prior = marginal(joint, (0,))
    log_x0 = torch.log(torch.tensor(prior).clamp(min=1e-30)).view(1, K + 1, 1)
    for t in range(T):
        expected = marginal(joint, (t + 1,))
        assert np.allclose(tiny.q_pred(log_x0, t).exp().view(-1).numpy(), expected, atol=1e-12)


@pytest.mark.parametrize("span", [1, 2, 3, T])
def test_posterior_equals_bayes_by_enumeration(tiny, joint, span):
    """p(x_s | x_t) from the model's x0 prediction, for one step (span 1) and skipped spans."""
    gen = torch.Generator().manual_seed(span)
    for t in range(T):
        s = max(t - span, -1)
        if s == -1:  # x_s is x0 itself
            p2 = marginal(joint, (0, t + 1))
            p3 = np.einsum("ij,im->ijm", np.eye(K + 1), p2)
        else:
            p3 = marginal(joint, (0, s + 1, t + 1))  # P[x0, x_s, x_t]
        # q(x_s | x_t, x0 = j) by Bayes on the enumerated joint, for every code j and observed x_t
        cond = p3 / p3.sum(axis=1, keepdims=True).clip(min=1e-300)
        x_t = torch.arange(K + 1).view(1, K + 1)  # every class observed once
        # (a) the exact Bayes x0-posterior given x_t: the result must be the exact p(x_s | x_t)
        pm = p3.sum(axis=1)  # P[x0, x_t]
        exact_x0 = pm[:K] / pm[:K].sum(axis=0, keepdims=True)
        log_hat = torch.log(torch.tensor(exact_x0).clamp(min=1e-300)).unsqueeze(0)
        got = tiny.q_posterior(log_hat, x_t, t, prev_t=s).exp()[0].numpy()
        exact = p3.sum(axis=0) / p3.sum(axis=(0, 1))
        assert np.allclose(got, exact, atol=1e-10), (t, s)
        # (b) any prediction p_hat: sum_j p_hat(j) q(x_s | x_t, x0 = j)
        log_hat = random_log_dist(gen, (1, K, K + 1))
        got = tiny.q_posterior(log_hat, x_t, t, prev_t=s).exp()[0].numpy()
        expected = np.einsum("jm,jim->im", log_hat[0].exp().numpy(), cond[:K])
        assert np.allclose(got, expected, atol=1e-10), (t, s)
        assert np.allclose(got.sum(axis=0), 1.0, atol=1e-10)


def test_posterior_to_x0_is_the_prediction(tiny):
    gen = torch.Generator().manual_seed(3)
    log_hat = random_log_dist(gen, (2, K, 6))
    x_t = torch.tensor([[0, 1, K, K, 3, 2], [K, K, K, 0, 0, 1]])
    for t in range(T):
        got = tiny.q_posterior(log_hat, x_t, t, prev_t=-1).exp()
        assert torch.allclose(got[:, :K], log_hat.exp(), atol=1e-12)
        assert float(got[:, K].max()) < 1e-25


def test_every_distribution_sums_to_one_at_full_scale():
    s = MaskReplaceSchedule(num_codes=64)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randint(0, 64, (4, 20), generator=gen)
    for t in (0, 1, 50, 98, 99):
        log_q = s.q_pred(log_onehot(x0, 65).double(), t)
        assert torch.allclose(log_q.exp().sum(1), torch.ones(4, 20, dtype=torch.float64), atol=1e-9)
        x_t = s.q_sample(x0, t, generator=gen)
        for prev in {t - 1, max(t - 7, -1), -1}:
            post = s.q_posterior(random_log_dist(gen, (4, 64, 20)), x_t, t, prev_t=prev)
            assert torch.allclose(post.exp().sum(1), torch.ones(4, 20, dtype=torch.float64), atol=1e-9)
        post32 = s.q_posterior(random_log_dist(gen, (4, 64, 20)).float(), x_t, t)
        assert torch.allclose(post32.exp().sum(1), torch.ones(4, 20), atol=1e-4)


def test_forward_sampling_matches_q(tiny):
    gen = torch.Generator().manual_seed(0)
    n = 20000
    x0 = torch.full((1, n), 2, dtype=torch.long)
    for t in (0, 2, 4):
        x_t = tiny.q_sample(x0, t, generator=gen)
        counts = torch.bincount(x_t.view(-1), minlength=K + 1).numpy()
        expected = tiny.q_pred(log_onehot(x0[:, :1], K + 1).double(), t).exp().view(-1).numpy() * n
        assert chisquare(counts, expected).pvalue > 1e-4, (t, counts, expected)
    # and the sampler is seeded
    a = tiny.q_sample(x0[:, :50], 3, generator=torch.Generator().manual_seed(5))
    b = tiny.q_sample(x0[:, :50], 3, generator=torch.Generator().manual_seed(5))
    assert torch.equal(a, b)


def test_pad_passes_through_and_is_never_sampled(tiny):
    x0 = torch.tensor([[0, 1, 2, 3, K + 1, K + 1]])
    x_t = tiny.q_sample(x0, T - 1, generator=torch.Generator().manual_seed(0))
    assert x_t[0, 4:].tolist() == [K + 1, K + 1]
    out = tiny.step(torch.log_softmax(torch.randn(1, K, 6, dtype=torch.float64), 1), 2, x_t,
                    generator=torch.Generator().manual_seed(0))
    assert out.prev_sample[0, 4:].tolist() == [K + 1, K + 1]
    assert int(out.prev_sample[0, :4].max()) <= K


def test_strided_timesteps_are_a_true_stride():
    s = MaskReplaceSchedule(num_codes=8)
    assert s.strided_timesteps(100).tolist() == list(range(99, -1, -1))
    assert s.strided_timesteps(10).tolist() == [99, 89, 79, 69, 59, 49, 39, 29, 19, 9]
    assert dict(s.timestep_pairs(10))[9] == -1 and dict(s.timestep_pairs(10))[99] == 89
    assert s.strided_timesteps(1).tolist() == [99]
    assert s.timestep_pairs(1) == [(99, -1)]
    steps = s.strided_timesteps(7).tolist()
    assert steps[0] == 99 and len(set(steps)) == 7 and steps == sorted(steps, reverse=True)
    for bad in (0, 101, 2.5, True):
        with pytest.raises(ValueError, match="num_steps"):
            s.strided_timesteps(bad)


def test_strided_sampling_ends_with_codes_and_repeats_with_a_seed():
    s = MaskReplaceSchedule(num_codes=8, num_timesteps=20)

    def run(seed: int) -> torch.Tensor:
        gen = torch.Generator().manual_seed(seed)
        x = torch.full((3, 10), 8, dtype=torch.long)
        x[2, 6:] = 9  # PAD
        for t, prev in s.timestep_pairs(4):
            x = s.step(torch.log_softmax(torch.randn(3, 8, 10, generator=gen), 1), t, x, generator=gen,
                       prev_t=prev).prev_sample
        return x

    a, b = run(0), run(0)
    assert torch.equal(a, b)
    assert int(a[:2].max()) < 8 and int(a[2, :6].max()) < 8 and a[2, 6:].tolist() == [9] * 4


def test_loss_is_zero_for_a_perfect_prediction_and_positive_otherwise():
    s = MaskReplaceSchedule(num_codes=16)
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randint(0, 16, (4, 12), generator=gen)
    t = torch.tensor([5, 30, 70, 99])
    x_t = s.q_sample(x0, t, generator=gen)
    pt = torch.full((4,), 0.01)
    perfect = s.predict_log_x0(log_onehot(x0, 17)[:, :16].double() * 1e3)
    out = s.training_loss(perfect, x0, x_t, t, pt)
    assert float(out.vb.abs().max()) < 1e-6
    noisy = s.predict_log_x0(torch.randn(4, 16, 12, generator=gen, dtype=torch.float64))
    out = s.training_loss(noisy, x0, x_t, t, pt)
    assert bool((out.vb > 0).all()) and bool((out.aux > 0).all())


def test_loss_terms_by_hand(tiny):
    """KL of the brute-force posteriors, decoder NLL at t = 0, the adaptive aux weight, the reduction."""
    gen = torch.Generator().manual_seed(4)
    x0 = torch.tensor([[1, 3, 0, K + 1], [2, 2, K + 1, K + 1]])
    t = torch.tensor([3, 0])
    pt = torch.tensor([0.25, 0.5], dtype=torch.float64)
    x_t = tiny.q_sample(x0, t, generator=gen)
    log_hat = random_log_dist(gen, (2, K, 4))
    out = tiny.training_loss(log_hat, x0, x_t, t, pt)

    mats = raw_one_step(TINY)
    cum = [np.eye(K + 1)]
    for q in mats:
        cum.append(q @ cum[-1])  # cum[t + 1] = Qbar_t

    def posterior(p0: np.ndarray, m: int, step: int) -> np.ndarray:
        lik = mats[step][m, :]  # q(x_t = m | x_{t-1} = i)
        out = np.zeros(K + 1)
        for j in range(K):
            out += p0[j] * lik * cum[step][:, j] / cum[step + 1][m, j]
        return out

    expected = []
    for b in range(2):
        vb = aux = 0.0
        for n in range(4):
            if x0[b, n] == K + 1:
                continue
            j, m, step = int(x0[b, n]), int(x_t[b, n]), int(t[b])
            p_hat = log_hat[b, :, n].exp().numpy()
            model = posterior(p_hat, m, step)
            true = posterior(np.eye(K)[j], m, step)
            nll = -np.log(model[j])
            kl = sum(p * np.log(p / q) for p, q in zip(true, model, strict=True) if p > 1e-20)
            vb += nll if step == 0 else kl
            aux += nll if step == 0 else -np.log(p_hat[j])
        weight = (1 - step / T) + 1
        expected.append((vb / pt[b].item(), weight * 5e-4 * aux / pt[b].item()))
    assert out.vb.tolist() == pytest.approx([e[0] for e in expected], rel=1e-6)
    assert out.aux.tolist() == pytest.approx([e[1] for e in expected], rel=1e-6)
    assert int(out.num_valid) == 5
    assert float(out.loss) == pytest.approx(sum(a + b for a, b in expected) / 5, rel=1e-6)


def test_padded_positions_do_not_change_the_loss():
    s = MaskReplaceSchedule(num_codes=16)
    gen = torch.Generator().manual_seed(2)
    x0 = torch.randint(0, 16, (2, 10), generator=gen)
    x0[0, 6:] = 17
    t = torch.tensor([40, 0])
    x_t = s.q_sample(x0, t, generator=gen)
    logits = torch.randn(2, 16, 10, generator=gen, dtype=torch.float64)
    base = s.training_loss(s.predict_log_x0(logits), x0, x_t, t, torch.ones(2)).loss
    logits[0, :, 6:] = torch.randn(16, 4, generator=gen, dtype=torch.float64) * 5
    changed = s.training_loss(s.predict_log_x0(logits), x0, x_t, t, torch.ones(2)).loss
    assert float(base) == pytest.approx(float(changed), rel=1e-12)
    with pytest.raises(ValueError, match="not MASK"):
        s.training_loss(s.predict_log_x0(logits), torch.full_like(x0, 16), x_t, t, torch.ones(2))


def test_importance_sampling_starts_after_warm_up_and_state_round_trips():
    s = TimestepSampler(4, min_count=2)  # the trainer's statistics, not the schedule's
    gen = torch.Generator().manual_seed(0)
    _, pt = s.sample(16, generator=gen)
    assert torch.allclose(pt, torch.full((16,), 0.25))  # uniform during warm-up
    for _ in range(3):
        s.update(torch.arange(4), torch.tensor([1.0, 1.0, 2.0, 4.0]))
    t, pt = s.sample(2000, generator=gen)
    weight = torch.sqrt(s.history + 1e-10) + 1e-4
    weight[0] = weight[1]
    p = (weight / weight.sum()).float()
    assert torch.allclose(pt, p[t])
    assert chisquare(torch.bincount(t, minlength=4).numpy(), p.double().numpy() * 2000).pvalue > 1e-4
    # repeated t in one batch: applied in batch order
    s.update(torch.tensor([3, 3]), torch.tensor([1.0, 2.0]))
    before = 0.9 * (0.9 * 0.0 + 0.1 * 16) + 0.1 * 16
    before = 0.9 * before + 0.1 * 16
    assert float(s.history[3]) == pytest.approx(0.9 * (0.9 * before + 0.1 * 1.0) + 0.1 * 4.0)
    # exact resume
    other = TimestepSampler(4, min_count=2)
    other.load_state_dict(s.state_dict())
    a = s.sample(8, generator=torch.Generator().manual_seed(1))
    b = other.sample(8, generator=torch.Generator().manual_seed(1))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    with pytest.raises(CheckpointError, match="lt_count"):
        other.load_state_dict({"lt_history": torch.zeros(4, dtype=torch.float64)})


def test_config_round_trip_gives_identical_steps(tmp_path):
    s = MaskReplaceSchedule(num_codes=8, num_timesteps=30, mask_end=0.9)
    s.save_pretrained(tmp_path)
    loaded = MaskReplaceSchedule.from_pretrained(tmp_path)
    assert loaded.config == s.config
    x = torch.full((2, 5), 8, dtype=torch.long)
    log_p = torch.log_softmax(torch.randn(2, 8, 5, generator=torch.Generator().manual_seed(0)), 1)
    a = s.step(log_p, 29, x, generator=torch.Generator().manual_seed(0))
    b = loaded.step(log_p, 29, x, generator=torch.Generator().manual_seed(0))
    assert torch.equal(a.prev_sample, b.prev_sample) and torch.equal(a.log_probs, b.log_probs)
    with pytest.raises(CheckpointError, match="not found"):
        MaskReplaceSchedule.from_pretrained(tmp_path / "missing")


def test_bad_configs_are_refused():
    with pytest.raises(ValueError, match="keep \\+ mask"):
        MaskReplaceSchedule(keep_start=0.9, mask_start=0.2)
    with pytest.raises(ValueError, match="strictly between"):
        MaskReplaceSchedule(keep_end=0.0)
    with pytest.raises(ValueError, match="negative replace"):
        # the replace mass shrinks while the keep mass is almost constant
        MaskReplaceSchedule(num_timesteps=3, keep_start=0.5, keep_end=0.49, mask_start=0.01, mask_end=0.5)


# ---------------------------------------------------------------------------
# diffusers' VQDiffusionScheduler: same schedule, same posterior (test-only dependency)
# ---------------------------------------------------------------------------


def _diffusers_scheduler(num_vec_classes: int):
    vq = pytest.importorskip("diffusers.schedulers.scheduling_vq_diffusion",
                             reason="diffusers is a test-only dependency (pip install diffusers)")
    return vq.VQDiffusionScheduler(num_vec_classes=num_vec_classes)


def test_tables_agree_with_diffusers():
    ref = _diffusers_scheduler(65)  # num_vec_classes = K + 1 (codes + MASK)
    ours = MaskReplaceSchedule(num_codes=64)
    for name in ("log_at", "log_bt", "log_ct"):
        assert torch.allclose(getattr(ours, name), getattr(ref, name), rtol=1e-6), name
    for name in ("log_cumprod_at", "log_cumprod_bt", "log_cumprod_ct"):
        # diffusers appends the identity entry (t = -1) at index T; ours reads it through t = -1
        assert torch.allclose(getattr(ours, name), getattr(ref, name)[:-1], rtol=1e-6), name


def test_posterior_agrees_with_diffusers():
    k = 64
    ref = _diffusers_scheduler(k + 1)
    ours = MaskReplaceSchedule(num_codes=k)
    gen = torch.Generator().manual_seed(0)
    x0 = torch.randint(0, k, (3, 40), generator=gen)
    for t in (0, 1, 2, 17, 50, 98, 99):
        x_t = ours.q_sample(x0, t, generator=gen)
        log_p = torch.log_softmax(torch.randn(3, k, 40, generator=gen) * 3, dim=1)
        expected = ref.q_posterior(log_p, x_t, torch.tensor(t)).exp()
        got = ours.q_posterior(log_p, x_t, t).exp()
        assert torch.allclose(got, expected, atol=2e-6, rtol=1e-4), t
        # q(x_t | x_0 = j): diffusers' cumulative rows, ours from q_pred of each code
        rows = ref.log_Q_t_transitioning_to_known_class(t=torch.tensor(t), x_t=x_t, log_onehot_x_t=log_onehot(
            x_t, k + 1), cumulative=True)
        codes = torch.arange(k)
        marg = ours.q_pred(log_onehot(codes.view(1, k), k + 1), t)[0]  # (K+1 classes of x_t, K codes of x_0)
        assert torch.allclose(rows.exp(), marg.exp()[x_t].permute(0, 2, 1), atol=1e-7, rtol=1e-4)
