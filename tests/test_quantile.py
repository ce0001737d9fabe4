"""Quantile losses, W1, the quantile projection and QR-TD against closed forms and exact solutions."""

import numpy as np
import pytest
import torch

from thesis_rl import quantile as q

# --------------------------------------------------------------------------------------------------
# Losses
# --------------------------------------------------------------------------------------------------


def test_pinball_loss_hand_values():
    u = torch.tensor([2.0, -2.0, 0.5, -0.5, 0.0])
    taus = torch.tensor([0.25, 0.25, 0.9, 0.9, 0.3])
    # u > 0: τ·u; u < 0: (τ - 1)·u = (1 - τ)|u|.
    expected = torch.tensor([0.5, 1.5, 0.45, 0.05, 0.0])
    torch.testing.assert_close(q.pinball_loss(u, taus), expected)


def test_pinball_loss_numpy_matches_torch():
    rng = np.random.default_rng(0)
    u = rng.normal(size=(3, 4, 5))
    taus = rng.uniform(size=(3, 4, 1))
    out_np = q.pinball_loss(u, taus)
    out_t = q.pinball_loss(torch.tensor(u), torch.tensor(taus))
    assert isinstance(out_np, np.ndarray)
    np.testing.assert_allclose(out_np, out_t.numpy())
    np.testing.assert_allclose(
        q.quantile_huber_loss(u, taus, 0.5),
        q.quantile_huber_loss(torch.tensor(u), torch.tensor(taus), 0.5).numpy(),
    )


def test_quantile_huber_tends_to_pinball():
    u = torch.linspace(-3, 3, 61, dtype=torch.float64)
    taus = torch.tensor(0.3, dtype=torch.float64)
    pinball = q.pinball_loss(u, taus)
    gaps = [
        (q.quantile_huber_loss(u, taus, kappa) - pinball).abs().max().item()
        for kappa in (1.0, 0.1, 0.01, 1e-4)
    ]
    # Outside [-κ, κ] the gap is |τ - 1{u<0}|·κ/2 ≤ κ/2; inside it is at most κ/2 too.
    for gap, kappa in zip(gaps, (1.0, 0.1, 0.01, 1e-4), strict=True):
        assert gap <= kappa / 2 + 1e-12
    assert gaps[-1] < 1e-4 and gaps[0] > 0.1
    torch.testing.assert_close(q.quantile_huber_loss(u, taus, 0.0), pinball)


def test_quantile_huber_is_asymmetric_square_inside_kappa():
    kappa = 2.0
    u = torch.linspace(-kappa, kappa, 41, dtype=torch.float64)
    taus = torch.tensor(0.8, dtype=torch.float64)
    weight = torch.where(u < 0, 1 - taus, taus)
    torch.testing.assert_close(q.quantile_huber_loss(u, taus, kappa), weight * u**2 / (2 * kappa))
    # and linear with slope |τ - 1{u<0}| outside, offset by κ/2
    u_out = torch.tensor([3.0, -5.0], dtype=torch.float64)
    expected = torch.tensor([0.8 * (3 - 1), 0.2 * (5 - 1)], dtype=torch.float64)
    torch.testing.assert_close(q.quantile_huber_loss(u_out, taus, kappa), expected)


@pytest.mark.parametrize("kappa", [0.0, 0.05])
def test_expected_loss_gradient_points_to_the_quantile(kappa):
    # Minimising E[ρ_τ(Z - θ)] moves θ toward F^{-1}(τ): dL/dθ = F(θ) - τ (pinball).
    gen = torch.Generator().manual_seed(0)
    z = torch.randn(200_000, generator=gen, dtype=torch.float64)  # N(0, 1)
    tau = 0.8
    true_q = 0.8416212335729143  # Φ^{-1}(0.8)
    for theta0, sign in ((true_q - 0.5, -1), (true_q + 0.5, +1)):
        theta = torch.tensor(theta0, dtype=torch.float64, requires_grad=True)
        loss = q.quantile_huber_loss(
            z - theta, torch.tensor(tau, dtype=torch.float64), kappa
        ).mean()
        loss.backward()
        assert np.sign(theta.grad.item()) == sign
    if kappa == 0.0:  # the gradient is exactly F_n(θ) - τ for the empirical CDF F_n
        theta = torch.tensor(0.0, dtype=torch.float64, requires_grad=True)
        q.pinball_loss(z - theta, torch.tensor(tau, dtype=torch.float64)).mean().backward()
        assert theta.grad.item() == pytest.approx((z < 0).double().mean().item() - tau, abs=1e-12)


def test_minimiser_of_mean_pinball_is_sample_quantile():
    rng = np.random.default_rng(1)
    sample = rng.exponential(size=101)
    for tau in (0.1, 0.37, 0.5, 0.93):
        # the loss is convex, piecewise linear with kinks at the sample points
        losses = [q.pinball_loss(sample - c, tau).mean() for c in sample]
        best = sample[int(np.argmin(losses))]
        k = int(np.ceil(101 * tau))  # 101·τ is not an integer for these τ: a unique minimiser
        assert best == np.sort(sample)[k - 1]
        assert best == q.quantile_function(sample, None, tau)


def test_broadcasting_shapes():
    B, N, N_prime = 3, 4, 5
    u = torch.randn(B, N, N_prime)
    taus = torch.rand(B, N, 1)
    assert q.pinball_loss(u, taus).shape == (B, N, N_prime)
    assert q.quantile_huber_loss(u, taus, 1.0).shape == (B, N, N_prime)
    with pytest.raises(ValueError, match="do not broadcast"):
        q.pinball_loss(u, torch.rand(B, N))  # (B, N) against (B, N, N') is the classic mistake


def test_quantile_td_loss_reduction_and_detached_target():
    gen = torch.Generator().manual_seed(0)
    B, N, N_prime, kappa = 4, 3, 5, 1.0
    pred = torch.randn(B, N, generator=gen, requires_grad=True)
    target = torch.randn(B, N_prime, generator=gen, requires_grad=True)
    taus = torch.rand(B, N, generator=gen)
    loss = q.quantile_td_loss(pred, target, taus, kappa)
    manual = 0.0
    for b in range(B):
        for i in range(N):
            for j in range(N_prime):
                u = target[b, j].item() - pred[b, i].item()
                w = abs(taus[b, i].item() - (u < 0))
                h = 0.5 * u * u if abs(u) <= kappa else kappa * (abs(u) - 0.5 * kappa)
                manual += w * h / kappa / N_prime / B
    assert loss.item() == pytest.approx(manual, rel=1e-5)
    loss.backward()
    assert target.grad is None and pred.grad is not None and pred.grad.abs().sum() > 0


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: q.pinball_loss(torch.zeros(3), torch.tensor([0.1, 1.2, 0.5])), r"\[0, 1\]"),
        (lambda: q.pinball_loss(np.zeros(2), np.array([-0.1, 0.5])), r"\[0, 1\]"),
        (lambda: q.quantile_huber_loss(torch.zeros(3), torch.rand(3), -1.0), "kappa"),
        (
            lambda: q.quantile_td_loss(torch.zeros(2, 3), torch.zeros(3, 4), torch.rand(2, 3)),
            "batch",
        ),
        (
            lambda: q.quantile_td_loss(torch.zeros(2, 3), torch.zeros(2, 4), torch.rand(2, 4)),
            "shape",
        ),
        (lambda: q.quantile_td_loss(torch.zeros(6), torch.zeros(2, 4), torch.rand(6)), "2-D"),
        (lambda: q.wasserstein1([0, 1], [0], [0.5, 0.6]), "sum to 1"),
        (lambda: q.wasserstein1([0, 1], [0], [0.5]), "same length"),
        (lambda: q.quantile_midpoints(0), "positive integer"),
        (lambda: q.quantile_function([0.0, 1.0], None, 1.5), r"\[0, 1\]"),
    ],
)
def test_bad_input_raises_clear_errors(call, match):
    with pytest.raises(ValueError, match=match):
        call()


# --------------------------------------------------------------------------------------------------
# W1 and the quantile projection
# --------------------------------------------------------------------------------------------------


def test_w1_of_point_masses_is_their_distance():
    assert q.wasserstein1([2.0], [-1.5]) == pytest.approx(3.5)
    assert q.wasserstein1_quantile_form([2.0], [-1.5]) == pytest.approx(3.5)
    assert q.wasserstein1([0.0, 1.0], [0.0, 1.0]) == 0.0
    # a shift by c moves every atom by c
    assert q.wasserstein1(
        [0.0, 1.0, 5.0], [0.7, 1.7, 5.7], [0.2, 0.3, 0.5], [0.2, 0.3, 0.5]
    ) == pytest.approx(0.7)


def test_w1_cdf_form_equals_quantile_form_and_scipy():
    from scipy.stats import wasserstein_distance

    rng = np.random.default_rng(3)
    for _ in range(20):
        u, y = rng.normal(size=7), rng.normal(1.0, 2.0, size=4)
        pu, py = rng.dirichlet(np.ones(7)), rng.dirichlet(np.ones(4))
        w_cdf = q.wasserstein1(u, y, pu, py)
        assert w_cdf == pytest.approx(q.wasserstein1_quantile_form(u, y, pu, py), abs=1e-12)
        assert w_cdf == pytest.approx(wasserstein_distance(u, y, pu, py), abs=1e-12)


def test_quantile_midpoints():
    np.testing.assert_allclose(q.quantile_midpoints(4), [0.125, 0.375, 0.625, 0.875])
    assert q.quantile_midpoints(1).tolist() == [0.5]


def test_quantile_projection_of_uniform_atoms():
    # M equally spaced atoms of U(0, 1): (k - 1/2)/M. With M = 100, N = 4 each bin holds 25 atoms and
    # F^{-1}(τ̂_i) is the atom at index ceil(100·τ̂_i) - 1.
    M, N = 100, 4
    atoms = (np.arange(M) + 0.5) / M
    theta = q.quantile_projection(atoms, None, N)
    np.testing.assert_allclose(theta, atoms[[12, 37, 62, 87]])
    # W1 to the projection: 25 atoms per bin, |a - θ| summed; the midpoint choice beats others.
    w_mid = q.w1_to_atoms(atoms, None, theta)
    expected = np.mean(np.abs(atoms - np.repeat(theta, M // N)))
    assert w_mid == pytest.approx(expected, abs=1e-12)
    for levels in ((np.arange(N) + 1) / N, np.arange(N) / N, (np.arange(N) + 0.25) / N):
        other = q.quantile_function(atoms, None, levels)
        assert q.w1_to_atoms(atoms, None, other) > w_mid


def test_quantile_projection_is_w1_optimal_among_random_atoms():
    rng = np.random.default_rng(4)
    values, probs = rng.normal(size=12), rng.dirichlet(np.ones(12))
    N = 3
    best = q.w1_to_atoms(values, probs, q.quantile_projection(values, probs, N))
    for _ in range(300):
        assert q.w1_to_atoms(values, probs, rng.normal(size=N)) >= best - 1e-12


def test_quantile_function_is_left_inverse_of_cdf():
    values, probs = np.array([-1.0, 0.0, 2.0]), np.array([0.1, 0.2, 0.7])
    np.testing.assert_allclose(
        q.quantile_function(values, probs, [0.05, 0.1, 0.1001, 0.3, 0.31, 1.0]),
        [-1.0, -1.0, 0.0, 0.0, 2.0, 2.0],
    )
    np.testing.assert_allclose(q.cdf(values, probs, [-2, -1, 1, 2]), [0.0, 0.1, 0.3, 1.0])
