"""unioma.gromov.fgw_barycenters against POT's on the same inputs and start: X and C to
rounding, the same rounds, the log's entries, and the refusals."""

import warnings

import numpy as np
import ot
import pytest

from unioma import gromov


def graph(rng, n, d):
    x = rng.uniform(-1, 1, size=(n, d))
    c = ot.dist(x, x, metric="euclidean")
    return c / c.max(), x


def problem(seed, kl=False):
    rng = np.random.default_rng(seed)
    sizes = rng.integers(6, 14, size=int(rng.integers(2, 4)))
    Cs, Ys = zip(*(graph(rng, int(n), 2) for n in sizes))
    Cs = [c + 0.1 for c in Cs] if kl else list(Cs)
    ps = [rng.dirichlet(np.ones(len(c))) for c in Cs] if seed % 2 else None
    lam = list(rng.dirichlet(np.ones(len(Cs))))
    return list(Ys), Cs, ps, lam


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(
    "kw",
    [
        dict(),
        dict(alpha=0.2, stop_criterion="loss"),
        dict(alpha=0.8, warmstartT=True),
        dict(loss_fun="kl_loss", alpha=0.6),
    ],
    ids=["defaults", "loss_rule", "warm", "kl"],
)
def test_the_barycenter_is_pots_from_the_same_start(seed, kw):
    Ys, Cs, ps, lam = problem(seed, kl=kw.get("loss_fun") == "kl_loss")
    N = 8
    args = dict(ps=ps, lambdas=lam, max_iter=15, random_state=seed, log=True, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Xp, Cp, lp = ot.gromov.fgw_barycenters(N, Ys, Cs, **args)
    X, C, lg = gromov.fgw_barycenters(N, Ys, Cs, **args)
    np.testing.assert_allclose(X, Xp, rtol=0, atol=1e-9)
    np.testing.assert_allclose(C, Cp, rtol=0, atol=1e-9)
    keys = ["err_feature", "err_structure"] if kw.get("stop_criterion", "barycenter") == "barycenter" else ["loss", "err_rel_loss"]
    for k in keys:
        np.testing.assert_allclose(lg[k], lp[k], rtol=1e-8, atol=1e-12)
    for T, Tp in zip(lg["T"], lp["T"]):
        np.testing.assert_allclose(T, Tp, rtol=0, atol=1e-9)
    for M, Mp in zip(lg["Ms"], lp["Ms"]):
        np.testing.assert_allclose(M, Mp, rtol=0, atol=1e-9)


def test_fixed_blocks_and_given_starts():
    Ys, Cs, ps, lam = problem(3)
    rng = np.random.default_rng(0)
    C0, X0 = graph(rng, 7, 2)
    for kw in (dict(fixed_structure=True, init_C=C0), dict(fixed_features=True, init_X=X0, init_C=C0)):
        Xp, Cp = ot.gromov.fgw_barycenters(7, Ys, Cs, ps=ps, lambdas=lam, max_iter=10, **kw)
        X, C = gromov.fgw_barycenters(7, Ys, Cs, ps=ps, lambdas=lam, max_iter=10, **kw)
        np.testing.assert_allclose(X, Xp, rtol=0, atol=1e-9)
        np.testing.assert_allclose(C, Cp, rtol=0, atol=1e-9)
    X, C = gromov.fgw_barycenters(7, Ys, Cs, fixed_structure=True, init_C=C0)
    np.testing.assert_array_equal(C, C0)


def test_refusals():
    Ys, Cs, _, _ = problem(0)
    with pytest.raises(ValueError, match="init_C"):
        gromov.fgw_barycenters(5, Ys, Cs, fixed_structure=True)
    with pytest.raises(ValueError, match="init_X"):
        gromov.fgw_barycenters(5, Ys, Cs, fixed_features=True)
    with pytest.raises(ValueError, match="stop_criterion"):
        gromov.fgw_barycenters(5, Ys, Cs, stop_criterion="x")
    with pytest.raises(NotImplementedError, match="armijo"):
        gromov.fgw_barycenters(5, Ys, Cs, armijo=True)
    with pytest.raises(ValueError, match="alpha"):
        gromov.fgw_barycenters(5, Ys, Cs, alpha=1.5)
    with pytest.raises(ValueError, match="Ys"):
        gromov.fgw_barycenters(5, [Ys[0], Ys[1][:, :1]], Cs[:2])
    with pytest.raises(ValueError, match="NaN"):
        gromov.fgw_barycenters(5, [Ys[0] * np.nan, Ys[1]], Cs[:2])
    with pytest.raises(ValueError, match="structures Cs"):
        gromov.fgw_barycenters(5, Ys[:1], Cs[:2])
    with pytest.raises(ValueError, match="Deprecated"):
        gromov.fgw_barycenters(5, [y.tolist() for y in Ys], Cs)
