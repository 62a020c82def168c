"""unioma.gromov.lowrank_gromov_wasserstein_samples against POT 0.9.7.post1: POT's start, so
POT's factors to rounding (its logged values to the Dykstra threshold); the value as the plan's
objective, marginals, options, warnings and refusals."""

import warnings

import numpy as np
import ot
import pytest

from unioma import gromov


def clouds(seed, ns=60, nt=45, ds=2, dt=3):
    rng = np.random.default_rng(seed)
    xs = np.vstack([rng.normal(size=(ns // 2, ds)) * 0.4 + 1.5,
                    rng.normal(size=(ns - ns // 2, ds)) * 0.7 - 1.0])
    xt = np.vstack([rng.normal(size=(nt // 3, dt)) * 0.3 + 2.0,
                    rng.normal(size=(nt - nt // 3, dt)) * 0.6])
    return xs, xt


def weights(rng, n):
    w = rng.uniform(0.5, 1.5, n)
    return w / w.sum()


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("rank", [2, 5, 10])
def test_follows_pot(seed, rank):
    xs, xt = clouds(seed)
    rng = np.random.default_rng(100 + seed)
    a, b = weights(rng, len(xs)), weights(rng, len(xt))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Qp, Rp, gp, lp = ot.gromov.lowrank_gromov_wasserstein_samples(
            xs, xt, a, b, rank=rank, log=True)
        Q, R, g, lg = gromov.lowrank_gromov_wasserstein_samples(xs, xt, a, b, rank=rank, log=True)
    assert Q.shape == (len(xs), rank) and R.shape == (len(xt), rank) and g.shape == (rank,)
    np.testing.assert_allclose(Q, Qp, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(R, Rp, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(g, gp, rtol=1e-6, atol=1e-12)
    # POT's log puts a and b in the constant term and an older g in one factor (see the
    # docstring): the figures agree to the Dykstra threshold, not to rounding.
    for key in ("value", "value_quad"):
        assert abs(lg[key] - float(lp[key])) <= 5e-3 * abs(float(lp[key])), key
    # The plan's marginals within Dykstra's threshold (L1, both summed).
    P = (Q / g) @ R.T
    err = np.abs(P.sum(1) - a).sum() + np.abs(P.sum(0) - b).sum()
    assert err <= 1e-3 + 1e-12
    assert lg["n_iter"] >= 1 and isinstance(lg["converged"], bool)


def test_value_is_the_plans_objective():
    xs, xt = clouds(7, 40, 30)
    Q, R, g, lg = gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=4, log=True,
                                                            rescale_cost=False, warn=False)
    assert lg["value"] == lg["value_quad"] == lg["value_unscaled"]
    # Without rescaling, the costs are the squared distances themselves.
    def sq(x):
        s = (x * x).sum(1)
        return np.maximum(s[:, None] + s[None, :] - 2 * x @ x.T, 0)
    P = (Q / g) @ R.T
    A, B = sq(xs), sq(xt)
    p, q = P.sum(1), P.sum(0)
    dense = p @ (A * A) @ p + q @ (B * B) @ q - 2 * np.sum(P * (A @ P @ B))
    assert abs(lg["value"] - dense) <= 1e-9 * abs(dense)


def test_entropy_term_and_seed():
    xs, xt = clouds(3, 30, 30)
    Q, R, g, l0 = gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, reg=0.1, log=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Qp, _, _ = ot.gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, reg=0.1)
    np.testing.assert_allclose(Q, Qp, rtol=1e-6, atol=1e-12)
    neg_entropy = sum(float(np.sum(x * np.log(x + 1e-16))) for x in (Q, R, g))
    assert abs(l0["value"] - l0["value_quad"] - 0.1 * neg_entropy) <= 1e-9 * abs(neg_entropy)
    one = gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, seed_init=5)
    two = gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, seed_init=5)
    other = gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, seed_init=6)
    assert all(np.array_equal(u, v) for u, v in zip(one, two))
    assert not np.array_equal(one[0], other[0])


def test_float32_in_float32_out():
    xs, xt = clouds(2, 30, 20)
    Q, R, g = gromov.lowrank_gromov_wasserstein_samples(xs.astype(np.float32),
                                                        xt.astype(np.float32), rank=3)
    assert Q.dtype == R.dtype == g.dtype == np.float32


def test_did_not_converge_warns_as_pot():
    xs, xt = clouds(4, 30, 30)
    with pytest.warns(UserWarning, match="did not converge"):
        gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=3, numItermax=1, stopThr=0.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rank": 0}, "rank"),
        ({"rank": 31}, "rank"),
        ({"alpha": 0.5, "rank": 3}, "alpha"),
        ({"alpha": -1.0}, "alpha"),
        ({"reg": float("nan")}, "reg"),
        ({"numItermax": 0}, "numItermax"),
        ({"a": np.full(29, 1 / 29)}, "a"),
        ({"a": np.r_[-0.1, np.full(29, 1.1 / 29)]}, "a"),
        ({"b": np.full(30, 0.5)}, "b"),
        ({"gamma_init": "fast"}, "gamma_init"),
    ],
)
def test_bad_input_is_refused_by_name(kwargs, match):
    xs, xt = clouds(5, 30, 30)
    err = NotImplementedError if "gamma_init" in kwargs else (ValueError, TypeError)
    with pytest.raises(err, match=match):
        gromov.lowrank_gromov_wasserstein_samples(xs, xt, **kwargs)


def test_non_finite_clouds_and_factored_costs_are_refused():
    xs, xt = clouds(6, 20, 20)
    bad = xs.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="xs has a non-finite"):
        gromov.lowrank_gromov_wasserstein_samples(bad, xt, rank=2)
    with pytest.raises(ValueError, match="xt has a non-finite"):
        gromov.lowrank_gromov_wasserstein_samples(xs, np.full_like(xt, np.inf), rank=2)
    with pytest.raises(NotImplementedError, match="cost_factorized"):
        gromov.lowrank_gromov_wasserstein_samples(xs, xt, cost_factorized_Xs=(xs, xs))
