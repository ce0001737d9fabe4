"""VaR, CVaR and distortion risk measures against closed forms and exact small cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy import integrate, stats

from thesis_rl import risk

ALPHAS = [0.01, 0.05, 0.1, 0.25, 0.5, 0.9, 1.0]
BAD_ALPHAS = [0, 0.0, -0.1, 1.5, float("nan"), float("inf"), -float("inf")]


def normal_cvar(mu, sigma, alpha):
    """Lower-tail CVaR of N(mu, sigma^2): mu - sigma * phi(Phi^{-1}(alpha)) / alpha."""
    return mu - sigma * stats.norm.pdf(stats.norm.ppf(alpha)) / alpha


def exponential_cvar(rate, alpha):
    """Lower-tail CVaR of Exp(rate): (1 + (1 - alpha) ln(1 - alpha) / alpha) / rate."""
    if alpha == 1.0:
        return 1.0 / rate
    return (1.0 + (1.0 - alpha) * math.log1p(-alpha) / alpha) / rate


@pytest.fixture
def sample():
    return np.random.default_rng(1).normal(0.3, 2.0, size=501)


# ---------------------------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", ALPHAS)
def test_uniform_cvar_is_half_alpha_by_quadrature(alpha):
    assert risk.cvar_of_quantile_fn(lambda u: u, alpha) == pytest.approx(alpha / 2, rel=1e-12)


@pytest.mark.parametrize("alpha", [0.1, 0.3, 0.5])
def test_uniform_cvar_of_exact_quantile_grid(alpha):
    # 1000 equal atoms at the bin midpoints (i + 1/2)/1000: the tail holds exactly 1000*alpha atoms.
    n = 1000
    grid = (np.arange(n) + 0.5) / n
    assert risk.cvar(grid, alpha) == pytest.approx(alpha / 2, rel=1e-12)


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize(("mu", "sigma"), [(0.0, 1.0), (2.0, 0.5), (-10.0, 3.0)])
def test_normal_closed_form_by_quadrature(alpha, mu, sigma):
    q = lambda u: stats.norm.ppf(u, mu, sigma)  # noqa: E731
    assert risk.cvar_of_quantile_fn(q, alpha) == pytest.approx(
        normal_cvar(mu, sigma, alpha), rel=1e-10, abs=1e-10
    )


@pytest.mark.parametrize("alpha", ALPHAS)
@pytest.mark.parametrize("rate", [0.5, 1.0, 4.0])
def test_exponential_closed_form_by_quadrature(alpha, rate):
    q = lambda u: -np.log1p(-u) / rate  # noqa: E731
    assert risk.cvar_of_quantile_fn(q, alpha) == pytest.approx(
        exponential_cvar(rate, alpha), rel=1e-10
    )


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.5])
def test_negative_exponential_has_log_singular_quantile_and_closed_form(alpha):
    # Z = -X, X ~ Exp(1): F^{-1}(u) = ln(u), singular at 0; CVaR_alpha = ln(alpha) - 1.
    assert risk.cvar_of_quantile_fn(np.log, alpha) == pytest.approx(math.log(alpha) - 1, rel=1e-10)


def test_normal_closed_form_from_a_large_seeded_sample():
    z = np.random.default_rng(0).normal(size=400_000)
    # The CVaR estimator's standard error at alpha = 0.1 and this n is about 0.004.
    assert risk.cvar(z, 0.1) == pytest.approx(normal_cvar(0.0, 1.0, 0.1), abs=0.02)
    assert risk.var(z, 0.1) == pytest.approx(stats.norm.ppf(0.1), abs=0.02)


def test_tanh_sinh_weights_sum_to_one_and_nodes_inside():
    nodes, weights = risk.tanh_sinh_rule(101)
    assert weights.sum() == pytest.approx(1.0, abs=1e-13)
    assert nodes.min() > 0.0 and nodes.max() < 1.0
    assert np.all(np.diff(nodes) > 0)


# ---------------------------------------------------------------------------------------------
# Exact empirical definitions
# ---------------------------------------------------------------------------------------------


def test_atoms_five_zeros_ninety_five_ones():
    z = np.r_[np.zeros(5), np.ones(95)]
    assert risk.cvar(z, 0.1) == pytest.approx(0.5, rel=1e-12)
    assert risk.cvar(z, 0.05) == pytest.approx(0.0, abs=1e-12)
    assert risk.var(z, 0.05) == 0.0  # F(0) = 0.05 reaches the level exactly
    assert risk.var(z, 0.06) == 1.0
    assert risk.cvar_rockafellar_uryasev(z, 0.1) == pytest.approx(0.5, rel=1e-12)
    assert risk.cvar_dual_lp(z, 0.1)[0] == pytest.approx(0.5, rel=1e-9)
    # The naive conditional mean counts the whole boundary atom and so differs.
    assert risk.conditional_tail_mean(z, 0.1) == pytest.approx(0.95, rel=1e-12)


@pytest.mark.parametrize(("n", "k"), [(10, 8), (10, 9), (100, 10), (20, 11), (7, 5)])
def test_var_at_a_level_that_a_cumulative_sum_reaches_exactly(n, k):
    # F(z_(k)) = k/n exactly, but a float cumulative sum of n copies of 1/n falls a hair short of
    # k/n for these (n, k); the level must still count as reached.
    assert risk.var(np.arange(float(n)), k / n) == k - 1
    # The RU objective is flat on [z_(k), z_(k+1)] here; its maximiser may land anywhere on that top.
    nu = risk.cvar_rockafellar_uryasev(np.arange(float(n)), k / n, return_nu=True)[1]
    assert nu in (k - 1, k)


def test_same_atoms_as_weights():
    assert risk.cvar([0.0, 1.0], 0.1, weights=[5, 95]) == pytest.approx(0.5, rel=1e-12)
    assert risk.var([1.0, 0.0], 0.05, weights=[0.95, 0.05]) == 0.0


@pytest.mark.parametrize("alpha", ALPHAS)
def test_dice_game_cvar_closed_form(alpha):
    # -2000 w.p. 1/36, +200 w.p. 35/36 (thesis eq. 4.2).
    values, probs = np.array([-2000.0, 200.0]), np.array([1 / 36, 35 / 36])
    tail_bad = min(alpha, 1 / 36)
    expected = (tail_bad * -2000.0 + (alpha - tail_bad) * 200.0) / alpha
    assert risk.cvar(values, alpha, weights=probs) == pytest.approx(expected, rel=1e-12)
    assert risk.var(values, alpha, weights=probs) == (-2000.0 if alpha <= 1 / 36 else 200.0)
    assert risk.expectation(values, probs) == pytest.approx(5000 / 36, rel=1e-12)


@pytest.mark.parametrize("alpha", [0.1, 0.37, 1.0])
def test_cvar_at_one_is_the_mean_and_tail_mean_matches_at_integer_tails(sample, alpha):
    assert risk.cvar(sample, 1.0) == pytest.approx(sample.mean(), rel=1e-12)
    k = 50  # 50 of 500 distinct samples: F(VaR) = alpha exactly, so the naive tail mean agrees
    z = sample[:500]
    assert risk.conditional_tail_mean(z, k / 500) == pytest.approx(np.sort(z)[:k].mean(), rel=1e-12)
    assert risk.cvar(z, k / 500) == pytest.approx(np.sort(z)[:k].mean(), rel=1e-12)


def test_tail_weights_sum_to_alpha_with_fractional_boundary():
    z, mass = risk.tail_weights(np.arange(10.0), 0.25)
    assert mass.sum() == pytest.approx(0.25, rel=1e-12)
    np.testing.assert_allclose(mass, [0.1, 0.1, 0.05] + [0.0] * 7, atol=1e-15)
    np.testing.assert_array_equal(z, np.arange(10.0))


# ---------------------------------------------------------------------------------------------
# The forms agree: tail weights, quantile integral, Rockafellar–Uryasev, dual LP, distortion
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", ALPHAS)
def test_tail_rockafellar_uryasev_lp_and_distortion_agree(sample, alpha):
    c = risk.cvar(sample, alpha)
    assert risk.cvar_rockafellar_uryasev(sample, alpha) == pytest.approx(c, rel=1e-11, abs=1e-12)
    value, xi = risk.cvar_dual_lp(sample, alpha)
    assert value == pytest.approx(c, rel=1e-8, abs=1e-8)
    assert risk.distorted_expectation(sample, risk.Distortion("cvar", alpha=alpha)) == (
        pytest.approx(c, rel=1e-11, abs=1e-12)
    )
    # xi is feasible: 0 <= xi <= 1/alpha and E_P[xi] = 1
    assert xi.min() >= -1e-9 and xi.max() <= 1 / alpha + 1e-9
    assert xi.mean() == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("alpha", [0.1, 0.25, 0.5])
def test_lp_worst_case_density_is_one_over_alpha_on_the_tail(alpha):
    z = np.random.default_rng(3).permutation(np.arange(20.0))  # distinct, so the optimum is unique
    _, xi = risk.cvar_dual_lp(z, alpha)
    _, mass = risk.tail_weights(z, alpha)
    expected = np.empty_like(z)
    expected[np.argsort(z)] = mass / (alpha / len(z))  # xi = tail mass / (alpha p_i)
    np.testing.assert_allclose(xi, expected, atol=1e-8)


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.3, 1.0])
def test_rockafellar_uryasev_maximum_is_at_var(sample, alpha):
    v = risk.var(sample, alpha)
    grid = np.linspace(sample.min() - 1, sample.max() + 1, 2001)
    objective = risk.ru_objective(sample, grid, alpha)
    c = risk.cvar(sample, alpha)
    assert objective.max() <= c + 1e-12  # no nu beats CVaR
    assert risk.ru_objective(sample, v, alpha) == pytest.approx(c, rel=1e-12, abs=1e-12)
    value, nu = risk.cvar_rockafellar_uryasev(sample, alpha, return_nu=True)
    assert risk.ru_objective(sample, nu, alpha) == pytest.approx(value, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("alpha", [0.05, 0.2, 0.6])
def test_quantile_integral_of_the_empirical_distribution_agrees(alpha):
    z = np.sort(np.random.default_rng(4).exponential(size=200))
    # The empirical quantile function is a step function: z_(i) on ((i-1)/n, i/n].
    q = lambda u: z[np.minimum(np.ceil(u * len(z)).astype(int) - 1, len(z) - 1)]  # noqa: E731
    exact, _ = integrate.quad(q, 0, alpha, limit=1000, points=np.arange(1, 200) / 200)
    assert risk.cvar(z, alpha) == pytest.approx(exact / alpha, rel=1e-8)


@pytest.mark.parametrize("alpha", [0.1, 0.5])
def test_weighted_samples_equal_repeated_samples(alpha):
    rng = np.random.default_rng(5)
    z = rng.normal(size=30)
    counts = rng.integers(0, 6, size=30)
    counts[0] = 1
    repeated = np.repeat(z, counts)
    for fn in (risk.cvar, risk.var, risk.cvar_rockafellar_uryasev, risk.conditional_tail_mean):
        assert fn(z, alpha, weights=counts) == pytest.approx(fn(repeated, alpha), rel=1e-12)
    assert risk.cvar(z, alpha, weights=counts * 0.37) == pytest.approx(
        risk.cvar(repeated, alpha), rel=1e-12
    )


def test_cvar_is_non_decreasing_in_alpha(sample):
    alphas = np.linspace(0.001, 1.0, 400)
    values = np.array([risk.cvar(sample, a) for a in alphas])
    assert np.all(np.diff(values) >= -1e-12)
    assert values[0] == pytest.approx(sample.min())
    assert values[-1] == pytest.approx(sample.mean())


def test_coherence_translation_homogeneity_and_superadditivity():
    rng = np.random.default_rng(6)
    x, y = rng.normal(size=(2, 1000))
    y = y**3 - x  # dependent, skewed
    a = 0.1
    assert risk.cvar(3 * x + 2, a) == pytest.approx(3 * risk.cvar(x, a) + 2, rel=1e-12)
    assert risk.cvar(x + y, a) >= risk.cvar(x, a) + risk.cvar(y, a) - 1e-12


def test_bond_portfolio_var_breaks_superadditivity_cvar_does_not():
    loss, p = np.array([-100.0, 0.0]), np.array([0.04, 0.96])
    both = np.add.outer(loss, loss).ravel()  # independent bonds
    pboth = np.multiply.outer(p, p).ravel()
    assert risk.var(loss, 0.05, p) == 0.0
    assert risk.var(both, 0.05, pboth) == -100.0  # worse than 0 + 0
    assert risk.cvar(loss, 0.05, p) == pytest.approx(-80.0, rel=1e-12)
    assert risk.cvar(both, 0.05, pboth) == pytest.approx(-103.2, rel=1e-12)  # better than -160


# ---------------------------------------------------------------------------------------------
# Axes, numpy vs torch, gradients
# ---------------------------------------------------------------------------------------------


def test_batch_along_last_and_other_axes():
    z = np.random.default_rng(7).normal(size=(4, 50))
    rows = np.array([risk.cvar(r, 0.2) for r in z])
    np.testing.assert_allclose(risk.cvar(z, 0.2), rows, rtol=1e-12)
    np.testing.assert_allclose(risk.cvar(z.T, 0.2, axis=0), rows, rtol=1e-12)
    np.testing.assert_allclose(risk.cvar_rockafellar_uryasev(z, 0.2), rows, rtol=1e-12)
    np.testing.assert_allclose(risk.var(z.T, 0.2, axis=0), [risk.var(r, 0.2) for r in z])
    w = np.random.default_rng(8).random(50)
    np.testing.assert_allclose(
        risk.cvar(z, 0.2, weights=w), [risk.cvar(r, 0.2, weights=w) for r in z], rtol=1e-12
    )


@pytest.mark.parametrize(
    "fn",
    [
        risk.cvar,
        risk.var,
        risk.cvar_rockafellar_uryasev,
        risk.conditional_tail_mean,
        lambda z, a, **kw: risk.distorted_expectation(z, "wang", **kw),
        lambda z, a, **kw: risk.ru_objective(z, 0.1, a, **kw),
    ],
    ids=["cvar", "var", "ru", "tail_mean", "wang", "ru_objective"],
)
def test_torch_and_numpy_agree(fn):
    rng = np.random.default_rng(9)
    z, w = rng.normal(size=(3, 40)), rng.random(40)
    out_np = fn(z, 0.15, weights=w)
    out_t = fn(torch.tensor(z), 0.15, weights=torch.tensor(w))
    assert isinstance(out_t, torch.Tensor) and isinstance(out_np, np.ndarray)
    np.testing.assert_allclose(out_t.numpy(), out_np, rtol=1e-12)


def test_torch_keeps_float32_and_numpy_scalar_comes_back_as_float():
    z = torch.linspace(0, 1, 11)
    assert risk.cvar(z, 0.5).dtype == torch.float32
    assert isinstance(risk.cvar(np.arange(3.0), 0.5), float)


def test_torch_gradient_is_the_tail_mass_over_alpha():
    z = torch.tensor([5.0, 1.0, 3.0, 0.0, 9.0, 2.0, 8.0, 4.0, 7.0, 6.0], requires_grad=True)
    risk.cvar(z, 0.25).backward()
    expected = torch.zeros(10)
    expected[[3, 1]] = 0.1 / 0.25  # the two lowest atoms, whole
    expected[5] = 0.05 / 0.25  # the boundary atom, half of its 0.1
    torch.testing.assert_close(z.grad, expected)


def test_torch_gradient_flows_through_rockafellar_uryasev_and_distortion():
    z = torch.randn(64, generator=torch.Generator().manual_seed(0), requires_grad=True)
    (risk.cvar_rockafellar_uryasev(z, 0.1) + risk.distorted_expectation(z, "power")).backward()
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


def test_quantile_fn_may_answer_in_torch_and_stays_differentiable():
    scale = torch.tensor(2.0, requires_grad=True)
    c = risk.cvar_of_quantile_fn(lambda u: scale * torch.as_tensor(u), 0.5)
    c.backward()
    assert c.item() == pytest.approx(0.5, rel=1e-6)  # CVaR_0.5 of U(0, 2)
    assert scale.grad.item() == pytest.approx(0.25, rel=1e-6)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("alpha", BAD_ALPHAS, ids=repr)
@pytest.mark.parametrize(
    "fn",
    [
        risk.cvar,
        risk.var,
        risk.cvar_rockafellar_uryasev,
        risk.cvar_dual_lp,
        risk.conditional_tail_mean,
        lambda z, a: risk.ru_objective(z, 0.0, a),
        lambda z, a: risk.cvar_of_quantile_fn(lambda u: u, a),
        lambda z, a: risk.Distortion("cvar", alpha=a),
    ],
    ids=["cvar", "var", "ru", "lp", "tail_mean", "ru_objective", "quantile_fn", "Distortion"],
)
def test_bad_alpha_raises_with_the_value(fn, alpha):
    with pytest.raises(ValueError, match=r"\(0, 1\]") as info:
        fn([1.0, 2.0, 3.0], alpha)
    assert repr(alpha) in str(info.value)


def test_non_numeric_alpha_raises_value_error():
    with pytest.raises(ValueError, match="alpha"):
        risk.cvar([1.0], "a lot")


@pytest.mark.parametrize(
    ("samples", "weights", "match"),
    [
        ([], None, "empty"),
        (np.zeros((3, 0)), None, "empty"),
        (1.0, None, "at least one dimension"),
        ([1.0, float("nan")], None, "NaN"),
        ([1.0, float("inf")], None, "infinite"),
        ([1.0, 2.0], [1.0, -1.0], "non-negative"),
        ([1.0, 2.0], [0.0, 0.0], "sum to zero"),
        ([1.0, 2.0], [1.0, 2.0, 3.0], "do not match"),
        (np.zeros((2, 3)), np.ones((3, 2)), "do not match"),
        ([1.0, 2.0], [1.0, float("nan")], "NaN"),
    ],
)
def test_bad_samples_and_weights_raise(samples, weights, match):
    with pytest.raises(ValueError, match=match):
        risk.cvar(samples, 0.5, weights=weights)


def test_bad_axis_and_lp_batch_raise():
    with pytest.raises(ValueError, match="axis"):
        risk.cvar(np.zeros((2, 3)), 0.5, axis=2)
    with pytest.raises(ValueError, match="1-D"):
        risk.cvar_dual_lp(np.zeros((2, 3)), 0.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"name": "entropic"}, "unknown distortion"),
        ({"name": "cpw", "eta": 0.2}, r"\[0.28, 1\]"),
        ({"name": "cpw", "eta": 1.5}, r"\[0.28, 1\]"),
        ({"name": "wang", "eta": float("nan")}, "finite"),
        ({"name": "power", "eta": float("inf")}, "finite"),
        ({"name": "wang", "alpha": 0.1}, "no alpha"),
        ({"name": "cvar", "eta": 0.5}, "not eta"),
        ({"name": "neutral", "eta": 0.5}, "no parameter"),
    ],
)
def test_bad_distortion_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        risk.Distortion(**kwargs)


def test_bad_sampler_generator_and_quadrature_raise():
    with pytest.raises(ValueError, match="generator"):
        risk.sample_taus("cvar", 4, generator=0)
    with pytest.raises(ValueError, match="n_nodes"):
        risk.tanh_sinh_rule(2)
    with pytest.raises(ValueError, match="one value per level"):
        risk.cvar_of_quantile_fn(lambda u: u[:3], 0.5)
    with pytest.raises(ValueError, match="Distortion"):
        risk.as_distortion(0.1)


# ---------------------------------------------------------------------------------------------
# Distortions
# ---------------------------------------------------------------------------------------------

DISTORTIONS = [
    risk.Distortion("neutral"),
    risk.Distortion("cvar", alpha=0.1),
    risk.Distortion("cvar", alpha=0.6),
    risk.Distortion("wang"),
    risk.Distortion("wang", eta=0.5),
    risk.Distortion("cpw"),
    risk.Distortion("cpw", eta=risk.CPW_MIN_ETA),
    risk.Distortion("power"),
    risk.Distortion("power", eta=1.5),
]


def test_defaults_are_the_thesis_parameters():
    assert risk.Distortion("cvar").alpha == 0.1
    assert risk.Distortion("wang").eta == -0.75
    assert risk.Distortion("cpw").eta == 0.71
    assert risk.Distortion("power").eta == -2.0
    assert risk.as_distortion("wang") == risk.Distortion("wang", eta=-0.75)


@pytest.mark.parametrize("d", DISTORTIONS, ids=lambda d: d.label)
def test_distortion_weights_integrate_to_one(d):
    points = [d.alpha] if d.name == "cvar" else None
    total, _ = integrate.quad(
        lambda u: risk.distortion_weight(d, u), 0, 1, points=points, limit=200
    )
    assert total == pytest.approx(1.0, abs=1e-7)


@pytest.mark.parametrize("d", DISTORTIONS, ids=lambda d: d.label)
def test_level_map_is_increasing_and_inverse_of_distortion(d):
    v = np.linspace(0.0, 1.0, 20001)
    beta = risk.level_map(d, v)
    assert beta[0] == pytest.approx(0.0, abs=1e-15)
    assert np.all(np.diff(beta) > 0)
    # g inverts beta on [0, alpha] for CVaR; near 1, CPW at its smallest eta climbs to 1 only within
    # 1e-16 of v = 1, closer than float64 resolves, so the round trip is checked below 0.99.
    inner = v[1:-1] * 0.99 * (d.alpha or 1.0)
    np.testing.assert_allclose(risk.level_map(d, risk.distortion_fn(d, inner)), inner, atol=1e-12)


@pytest.mark.parametrize("d", DISTORTIONS, ids=lambda d: d.label)
def test_weight_is_derivative_of_distortion(d):
    u = np.linspace(0.02, 0.98, 49)
    u = u[np.abs(u - (d.alpha or 2.0)) > 0.01]  # keep away from the CVaR kink
    h = 1e-6
    numeric = (risk.distortion_fn(d, u + h) - risk.distortion_fn(d, u - h)) / (2 * h)
    np.testing.assert_allclose(risk.distortion_weight(d, u), numeric, rtol=1e-5, atol=1e-6)


def test_cvar_distortion_is_min_u_over_alpha():
    u = np.linspace(0, 1, 11)
    np.testing.assert_allclose(risk.distortion_fn("cvar", u), np.minimum(u / 0.1, 1.0))


@pytest.mark.parametrize("alpha", ALPHAS)
def test_cvar_distortion_expectation_equals_cvar(alpha):
    rng = np.random.default_rng(10)
    z, w = rng.normal(size=(2, 300))
    d = risk.Distortion("cvar", alpha=alpha)
    assert risk.distorted_expectation(z, d, weights=w**2) == pytest.approx(
        risk.cvar(z, alpha, weights=w**2), rel=1e-11, abs=1e-12
    )
    q = lambda u: stats.norm.ppf(u)  # noqa: E731
    assert risk.distorted_expectation_of_quantile_fn(q, d) == pytest.approx(
        risk.cvar_of_quantile_fn(q, alpha), rel=1e-12
    )


@pytest.mark.parametrize("eta", [-0.75, -0.2, 0.4])
def test_wang_of_a_normal_is_shifted_by_eta_sigma(eta):
    # Phi^{-1}(beta(v)) = Phi^{-1}(v) + eta, so the distorted mean of N(mu, s^2) is mu + eta * s.
    mu, s = 1.5, 2.0
    d = risk.Distortion("wang", eta=eta)
    q = lambda u: stats.norm.ppf(u, mu, s)  # noqa: E731
    assert risk.distorted_expectation_of_quantile_fn(q, d) == pytest.approx(mu + eta * s, rel=1e-10)
    z = stats.norm.ppf((np.arange(20000) + 0.5) / 20000, mu, s)
    assert risk.distorted_expectation(z, d) == pytest.approx(mu + eta * s, abs=5e-3)


@pytest.mark.parametrize("eta", [-2.0, -0.5, 0.0, 1.0])
def test_power_of_a_uniform_closed_form(eta):
    # E[beta(V)]: 1 - 1/(k + 1) for eta < 0 and 1/(k + 1) for eta >= 0, with k = 1/(1 + |eta|).
    k = 1 / (1 + abs(eta))
    expected = 1 / (k + 1) if eta >= 0 else 1 - 1 / (k + 1)
    d = risk.Distortion("power", eta=eta)
    assert risk.distorted_expectation_of_quantile_fn(lambda u: u, d) == pytest.approx(expected)
    grid = (np.arange(10000) + 0.5) / 10000
    assert risk.distorted_expectation(grid, d) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("d", DISTORTIONS, ids=lambda d: d.label)
def test_two_conventions_of_the_distorted_expectation_agree(d):
    # E[F^{-1}(beta(V))], V ~ U[0, 1]  ==  integral F^{-1}(u) g'(u) du, for an exponential law.
    q = lambda u: -np.log1p(-u)  # noqa: E731
    points = [d.alpha] if d.name == "cvar" else None
    direct, _ = integrate.quad(
        lambda u: q(u) * risk.distortion_weight(d, u), 0, 1, points=points, limit=200
    )
    assert risk.distorted_expectation_of_quantile_fn(q, d) == pytest.approx(direct, rel=1e-7)


@pytest.mark.parametrize("d", DISTORTIONS, ids=lambda d: d.label)
def test_sampled_levels_have_cdf_g(d):
    levels = risk.sample_taus(d, 100_000, np.random.default_rng(11))
    u = np.linspace(0.01, 0.99, 99)
    empirical = (np.sort(levels)[None, :] <= u[:, None]).mean(axis=1)
    # Kolmogorov–Smirnov: sup-distance 0.01 is ~3x the 1% critical value at n = 1e5.
    assert np.abs(empirical - risk.distortion_fn(d, u)).max() < 0.01


@pytest.mark.parametrize("alpha", [0.05, 0.1, 0.5])
def test_cvar_sampler_levels_lie_in_zero_alpha_and_their_mean_estimates_cvar(alpha):
    gen = torch.Generator().manual_seed(12)
    taus = risk.sample_taus(risk.Distortion("cvar", alpha=alpha), (200, 500), gen)
    assert taus.shape == (200, 500) and taus.dtype == torch.float32
    assert (taus >= 0).all() and (taus <= alpha).all()
    q = lambda u: torch.special.ndtri(u.double())  # noqa: E731
    estimate = q(taus).mean().item()
    exact = normal_cvar(0.0, 1.0, alpha)
    # 1e5 draws; the standard error of the mean of Phi^{-1}(alpha U) is below 0.003 here.
    assert estimate == pytest.approx(exact, abs=0.015)


def test_sampler_is_seeded_and_numpy_kind_follows_generator():
    a = risk.sample_taus("wang", (3, 4), torch.Generator().manual_seed(0))
    b = risk.sample_taus("wang", (3, 4), torch.Generator().manual_seed(0))
    torch.testing.assert_close(a, b)
    c = risk.sample_taus("power", 5, np.random.default_rng(0))
    assert isinstance(c, np.ndarray) and c.shape == (5,)
    torch.manual_seed(0)
    assert risk.sample_taus("neutral", 7).shape == (7,)
