"""unioma.gromov's fused and semi-relaxed GW against POT 0.9.7.post1: values at most POT's,
marginals, POT's log entries, and refusals."""

import warnings

import numpy as np
import ot
import pytest

from unioma import gromov


def dist(x, y=None):
    y = x if y is None else y
    c = np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(-1))
    return c / c.max()


TOL = 1e-9


def problem(seed, n1=14, n2=11):
    rng = np.random.default_rng(seed)
    C1 = dist(rng.normal(size=(n1, 2)))
    C2 = dist(rng.normal(size=(n2, 3)))
    M = dist(rng.normal(size=(n1, 2)), rng.normal(size=(n2, 2)))
    p = rng.uniform(0.5, 1.5, n1)
    p /= p.sum()
    q = rng.uniform(0.5, 1.5, n2)
    q /= q.sum()
    return M, C1, C2, p, q


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("alpha", [0.0, 0.3, 0.5, 1.0])
def test_fused_value_at_most_pot_with_exact_marginals(seed, alpha):
    M, C1, C2, p, q = problem(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # POT divides by alpha for its log at alpha = 0
        vp = float(ot.gromov.fused_gromov_wasserstein2(M, C1, C2, p, q, alpha=alpha))
    T, log = gromov.fused_gromov_wasserstein(M, C1, C2, p, q, alpha=alpha, log=True)
    assert log["fgw_dist"] <= vp + TOL, (log["fgw_dist"], vp)
    np.testing.assert_allclose(T.sum(axis=1), p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(T.sum(axis=0), q, rtol=0, atol=1e-9)
    # POT's split of the value into its two weighted terms.
    assert abs(log["lin_loss"] + log["quad_loss"] - log["fgw_dist"]) <= 1e-12
    assert abs(log["lin_loss"] - (1 - alpha) * float((M * T).sum())) <= 1e-12
    v, lg = gromov.fused_gromov_wasserstein2(M, C1, C2, p, q, alpha=alpha, log=True)
    assert v == log["fgw_dist"] and np.array_equal(lg["T"], T)


def test_fused_at_alpha_one_is_gw():
    M, C1, C2, p, q = problem(3)
    v = gromov.fused_gromov_wasserstein2(M, C1, C2, p, q, alpha=1.0)
    assert v == gromov.gromov_wasserstein2(C1, C2, p, q)


@pytest.mark.parametrize("seed", range(8))
def test_semirelaxed_value_at_most_pot_with_the_first_marginal_exact(seed):
    _, C1, C2, p, _ = problem(seed)
    vp = float(ot.gromov.semirelaxed_gromov_wasserstein2(C1, C2, p))
    T, log = gromov.semirelaxed_gromov_wasserstein(C1, C2, p, log=True)
    assert log["srgw_dist"] <= vp + TOL, (log["srgw_dist"], vp)
    np.testing.assert_allclose(T.sum(axis=1), p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(T.sum(axis=0), log["q"], rtol=0, atol=1e-12)
    assert gromov.semirelaxed_gromov_wasserstein2(C1, C2, p) == log["srgw_dist"]


@pytest.mark.parametrize("seed", range(6))
def test_semirelaxed_fused_value_at_most_pot(seed):
    M, C1, C2, p, _ = problem(seed)
    vp = float(ot.gromov.semirelaxed_fused_gromov_wasserstein2(M, C1, C2, p, alpha=0.5))
    v, log = gromov.semirelaxed_fused_gromov_wasserstein2(M, C1, C2, p, alpha=0.5, log=True)
    assert v <= vp + TOL, (v, vp)
    np.testing.assert_allclose(log["T"].sum(axis=1), p, rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_entropic_semirelaxed_matches_pot(seed):
    M, C1, C2, p, _ = problem(seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Tp = ot.gromov.entropic_semirelaxed_gromov_wasserstein(C1, C2, p, epsilon=0.1)
        Tfp = ot.gromov.entropic_semirelaxed_fused_gromov_wasserstein(
            M, C1, C2, p, epsilon=0.1, alpha=0.5
        )
    T = gromov.entropic_semirelaxed_gromov_wasserstein(C1, C2, p, epsilon=0.1)
    Tf = gromov.entropic_semirelaxed_fused_gromov_wasserstein(M, C1, C2, p, epsilon=0.1, alpha=0.5)
    assert np.abs(T - Tp).max() <= 1e-7
    assert np.abs(Tf - Tfp).max() <= 1e-7


def test_bad_input_is_a_value_error_naming_it():
    M, C1, C2, p, q = problem(0)
    for alpha in [-0.1, 1.5, float("nan")]:
        with pytest.raises(ValueError, match="alpha"):
            gromov.fused_gromov_wasserstein(M, C1, C2, p, q, alpha=alpha)
    bad = M.copy()
    bad[2, 3] = np.nan
    with pytest.raises(ValueError, match="M"):
        gromov.fused_gromov_wasserstein(bad, C1, C2, p, q)
    with pytest.raises(ValueError, match="M"):
        gromov.fused_gromov_wasserstein(M[:, :-1], C1, C2, p, q)
    with pytest.raises(ValueError, match="p"):
        gromov.semirelaxed_gromov_wasserstein(C1, C2, -p)
    with pytest.raises(ValueError, match="p"):
        gromov.semirelaxed_gromov_wasserstein(C1, C2, p * 2)
    with pytest.raises(NotImplementedError, match="armijo"):
        gromov.fused_gromov_wasserstein(M, C1, C2, armijo=True)
    with pytest.raises(NotImplementedError, match="kmeans"):
        gromov.semirelaxed_gromov_wasserstein(C1, C2, G0="kmeans")
    with pytest.raises(ValueError, match="epsilon"):
        gromov.entropic_semirelaxed_gromov_wasserstein(C1, C2, p, epsilon=-1.0)
