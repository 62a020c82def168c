"""POT-compatible Gromov–Wasserstein calls backed by the Rust solvers of `unioma_ot`.

`from unioma import gromov` can replace `ot.gromov` (POT 0.9.x) for the supported arguments:
the names, defaults, return conventions and the `gw_dist` entry of the `log=True` dictionary
are POT's. Arguments unioma does not implement raise `NotImplementedError`; see the support
table in `crates/unioma-py/README.md`. Inputs are NumPy arrays (float64 read in place in any
memory order, float32 converted once); the GIL is released during every solve.
"""

from __future__ import annotations

import warnings
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from . import _unioma
from ._arrays import (
    as_float,
    check_loss,
    check_symmetric,
    count,
    no_extra,
    opt_float,
    plan_like,
    real,
)

__all__ = [
    "fgw_barycenters",
    "gromov_wasserstein",
    "gromov_wasserstein2",
    "entropic_gromov_wasserstein",
    "entropic_gromov_wasserstein2",
    "fused_gromov_wasserstein",
    "fused_gromov_wasserstein2",
    "semirelaxed_gromov_wasserstein",
    "semirelaxed_gromov_wasserstein2",
    "semirelaxed_fused_gromov_wasserstein",
    "semirelaxed_fused_gromov_wasserstein2",
    "entropic_semirelaxed_gromov_wasserstein",
    "entropic_semirelaxed_gromov_wasserstein2",
    "entropic_semirelaxed_fused_gromov_wasserstein",
    "entropic_semirelaxed_fused_gromov_wasserstein2",
    "lowrank_gromov_wasserstein_samples",
    "gromov_barycenters",
    "gw_pairwise",
    "gw_batch",
]

ArrayLike = Any


def _value_like(value: float, c1: Any, zero_d: bool) -> Any:
    """POT's value type: `np.float64` for float64 inputs; otherwise C1's dtype, as a 0-d array
    (exact solver: `nx.from_numpy(value, type_as=C1)`) or a scalar (entropic: computed in C1's
    dtype)."""
    dt = np.asarray(c1).dtype
    if dt == np.float64:
        return np.float64(value)
    v = np.asarray(value).astype(dt)
    return v if zero_d else v[()]


def _exact(
    C1, C2, p, q, loss_fun, symmetric, armijo, G0, max_iter, tol_rel, tol_abs, kwargs, fname
):
    no_extra(fname, kwargs)
    if armijo:
        raise NotImplementedError(
            f"{fname}: armijo=True is not supported (unioma always uses the exact line search)"
        )
    loss = check_loss(loss_fun)
    c1, c2 = as_float(C1, "C1"), as_float(C2, "C2")
    plan, value, n_iter, converged = _unioma.gw(
        c1,
        c2,
        opt_float(p, "p"),
        opt_float(q, "q"),
        loss,
        check_symmetric(symmetric),
        count(max_iter, "max_iter"),
        real(tol_rel, "tol_rel"),
        real(tol_abs, "tol_abs"),
        opt_float(G0, "G0"),
    )
    log = {
        "gw_dist": _value_like(value, C1, True),
        "n_iter": n_iter,
        "converged": converged,
    }
    return plan_like(plan, C1), log


def gromov_wasserstein(
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    log: bool = False,
    armijo: bool = False,
    G0: Optional[ArrayLike] = None,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    **kwargs: Any,
):
    """The GW coupling between `(C1, p)` and `(C2, q)` by conditional gradient from `p qᵀ`
    (or `G0`), as `ot.gromov.gromov_wasserstein`. Returns `T`, or `(T, log)` with
    `log["gw_dist"]`, `log["n_iter"]`, `log["converged"]`."""
    T, lg = _exact(
        C1, C2, p, q, loss_fun, symmetric, armijo, G0, max_iter, tol_rel, tol_abs, kwargs,
        "gromov_wasserstein",
    )
    return (T, lg) if log else T


def gromov_wasserstein2(
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    log: bool = False,
    armijo: bool = False,
    G0: Optional[ArrayLike] = None,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    **kwargs: Any,
):
    """The GW value, as `ot.gromov.gromov_wasserstein2`. Returns `gw`, or `(gw, log)` with
    `log["gw_dist"]`, `log["T"]`, `log["n_iter"]`, `log["converged"]`."""
    T, lg = _exact(
        C1, C2, p, q, loss_fun, symmetric, armijo, G0, max_iter, tol_rel, tol_abs, kwargs,
        "gromov_wasserstein2",
    )
    lg["T"] = T
    return (lg["gw_dist"], lg) if log else lg["gw_dist"]


def _entropic(
    C1, C2, p, q, loss_fun, epsilon, symmetric, G0, max_iter, tol, solver, warmstart, verbose,
    kwargs, fname,
):
    no_extra(fname, kwargs)
    if solver not in ("PGD", "PPA"):
        raise ValueError("Unknown solver '%s'. Pick one in ['PGD', 'PPA']." % solver)
    loss = check_loss(loss_fun)
    if verbose:
        raise NotImplementedError(f"{fname}: verbose=True is not supported")
    # warmstart only changes where each Sinkhorn starts: unioma's log-domain Sinkhorn always
    # starts from the previous step's potentials, so both values give the same fixed point.
    del warmstart
    c1, c2 = as_float(C1, "C1"), as_float(C2, "C2")
    plan, value, n_iter, converged = _unioma.entropic_gw(
        c1,
        c2,
        opt_float(p, "p"),
        opt_float(q, "q"),
        loss,
        real(epsilon, "epsilon"),
        check_symmetric(symmetric),
        solver,
        count(max_iter, "max_iter"),
        real(tol, "tol"),
        opt_float(G0, "G0"),
    )
    log = {"gw_dist": _value_like(value, C1, False), "n_iter": n_iter, "converged": converged}
    return plan_like(plan, C1), log


def entropic_gromov_wasserstein(
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    epsilon: float = 0.1,
    symmetric: Optional[bool] = None,
    G0: Optional[ArrayLike] = None,
    max_iter: Union[int, float] = 1000,
    tol: float = 1e-9,
    solver: str = "PGD",
    warmstart: bool = False,
    verbose: bool = False,
    log: bool = False,
    **kwargs: Any,
):
    """Entropic GW coupling (projected gradient `PGD` or proximal point `PPA`, log-domain
    Sinkhorn), as `ot.gromov.entropic_gromov_wasserstein`. Returns `T` or `(T, log)`;
    `log["gw_dist"]` is the GW objective of `T` without the entropy term, as in POT."""
    T, lg = _entropic(
        C1, C2, p, q, loss_fun, epsilon, symmetric, G0, max_iter, tol, solver, warmstart,
        verbose, kwargs, "entropic_gromov_wasserstein",
    )
    return (T, lg) if log else T


def entropic_gromov_wasserstein2(
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    epsilon: float = 0.1,
    symmetric: Optional[bool] = None,
    G0: Optional[ArrayLike] = None,
    max_iter: Union[int, float] = 1000,
    tol: float = 1e-9,
    solver: str = "PGD",
    warmstart: bool = False,
    verbose: bool = False,
    log: bool = False,
    **kwargs: Any,
):
    """The entropic GW value, as `ot.gromov.entropic_gromov_wasserstein2`. Returns `gw` or
    `(gw, log)` with `log["T"]`."""
    T, lg = _entropic(
        C1, C2, p, q, loss_fun, epsilon, symmetric, G0, max_iter, tol, solver, warmstart,
        verbose, kwargs, "entropic_gromov_wasserstein2",
    )
    lg["T"] = T
    return (lg["gw_dist"], lg) if log else lg["gw_dist"]


# --- fused and semi-relaxed GW -----------------------------------------------------------------


def _start(G0: Any, fname: str) -> Optional[np.ndarray]:
    if isinstance(G0, str):
        raise NotImplementedError(
            f"{fname}: G0={G0!r} is not supported; give a plan, or None for the default start"
        )
    return opt_float(G0, "G0")


def _fused(M, C1, C2, p, q, loss_fun, symmetric, alpha, armijo, G0, max_iter, tol_rel, tol_abs,
           kwargs, fname):
    no_extra(fname, kwargs)
    if armijo:
        raise NotImplementedError(
            f"{fname}: armijo=True is not supported (unioma always uses the exact line search)"
        )
    a = real(alpha, "alpha")
    plan, value, lin, quad, n_iter, converged = _unioma.fgw(
        as_float(M, "M"),
        as_float(C1, "C1"),
        as_float(C2, "C2"),
        opt_float(p, "p"),
        opt_float(q, "q"),
        check_loss(loss_fun),
        check_symmetric(symmetric),
        a,
        count(max_iter, "max_iter"),
        real(tol_rel, "tol_rel"),
        real(tol_abs, "tol_abs"),
        _start(G0, fname),
    )
    log = {
        "fgw_dist": _value_like(value, M, True),
        "lin_loss": _value_like((1 - a) * lin, M, True),
        "quad_loss": _value_like(a * quad, M, True),
        "n_iter": n_iter,
        "converged": converged,
    }
    return plan_like(plan, C1), log


def fused_gromov_wasserstein(
    M: ArrayLike,
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    alpha: float = 0.5,
    armijo: bool = False,
    G0: Optional[ArrayLike] = None,
    log: bool = False,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    **kwargs: Any,
):
    """The fused GW coupling, minimising `(1 - alpha) <M, T> + alpha GW(T)` by conditional
    gradient with the exact line search, as `ot.gromov.fused_gromov_wasserstein`. Returns `T`,
    or `(T, log)` with `log["fgw_dist"]`, `log["lin_loss"]`, `log["quad_loss"]`."""
    T, lg = _fused(M, C1, C2, p, q, loss_fun, symmetric, alpha, armijo, G0, max_iter, tol_rel,
                   tol_abs, kwargs, "fused_gromov_wasserstein")
    return (T, lg) if log else T


def fused_gromov_wasserstein2(
    M: ArrayLike,
    C1: ArrayLike,
    C2: ArrayLike,
    p: Optional[ArrayLike] = None,
    q: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    alpha: float = 0.5,
    armijo: bool = False,
    G0: Optional[ArrayLike] = None,
    log: bool = False,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    **kwargs: Any,
):
    """The fused GW value, as `ot.gromov.fused_gromov_wasserstein2`. Returns `fgw`, or
    `(fgw, log)` with `log["T"]` as well."""
    T, lg = _fused(M, C1, C2, p, q, loss_fun, symmetric, alpha, armijo, G0, max_iter, tol_rel,
                   tol_abs, kwargs, "fused_gromov_wasserstein2")
    lg["T"] = T
    return (lg["fgw_dist"], lg) if log else lg["fgw_dist"]


def _semirelaxed(M, C1, C2, p, loss_fun, symmetric, alpha, G0, max_iter, tol, epsilon, kwargs,
                 fname, key):
    no_extra(fname, kwargs)
    like = C1 if M is None else M
    args = (
        opt_float(M, "M"),
        as_float(C1, "C1"),
        as_float(C2, "C2"),
        opt_float(p, "p"),
        check_loss(loss_fun),
        check_symmetric(symmetric),
        real(alpha, "alpha"),
    )
    if epsilon is None:
        tol_rel, tol_abs = tol
        out = _unioma.srgw(*args, count(max_iter, "max_iter"), real(tol_rel, "tol_rel"),
                           real(tol_abs, "tol_abs"), _start(G0, fname))
    else:
        out = _unioma.entropic_srgw(*args, real(epsilon, "epsilon"), count(max_iter, "max_iter"),
                                    real(tol, "tol"), _start(G0, fname))
    plan, value, lin, quad, q, n_iter, converged = out
    a = args[6]
    log = {
        key: _value_like(value, like, epsilon is None),
        "q": q.astype(np.asarray(like).dtype, copy=False),
        "n_iter": n_iter,
        "converged": converged,
    }
    if M is not None:
        log["lin_loss"] = _value_like((1 - a) * lin, like, epsilon is None)
        log["quad_loss"] = _value_like(a * quad, like, epsilon is None)
    return plan_like(plan, C1), log


def _feature_cost(M, fname):
    """A fused solve's feature cost must be given (`None` would solve the plain problem)."""
    if M is None:
        raise TypeError(f"{fname}: M (the feature cost matrix) is required; use the non-fused call without it")


def _finish(T, lg, key, log, value):
    if not value:
        return (T, lg) if log else T
    lg["T"] = T
    return (lg[key], lg) if log else lg[key]


def semirelaxed_gromov_wasserstein(C1, C2, p=None, loss_fun="square_loss", symmetric=None,
                                   log=False, G0=None, max_iter=1e4, tol_rel=1e-9, tol_abs=1e-9,
                                   random_state=0, **kwargs):
    """The semi-relaxed GW coupling (only the first marginal `p` fixed; the second, `q`, free)
    by conditional gradient, as `ot.gromov.semirelaxed_gromov_wasserstein`. Returns `T`, or
    `(T, log)` with `log["srgw_dist"]` and the free marginal `log["q"]`. `random_state` only
    matters for POT's named starts, which are not supported."""
    del random_state
    T, lg = _semirelaxed(None, C1, C2, p, loss_fun, symmetric, 1.0, G0, max_iter,
                         (tol_rel, tol_abs), None, kwargs, "semirelaxed_gromov_wasserstein",
                         "srgw_dist")
    return _finish(T, lg, "srgw_dist", log, False)


def semirelaxed_gromov_wasserstein2(C1, C2, p=None, loss_fun="square_loss", symmetric=None,
                                    log=False, G0=None, max_iter=1e4, tol_rel=1e-9, tol_abs=1e-9,
                                    random_state=0, **kwargs):
    """The semi-relaxed GW value, as `ot.gromov.semirelaxed_gromov_wasserstein2`."""
    del random_state
    T, lg = _semirelaxed(None, C1, C2, p, loss_fun, symmetric, 1.0, G0, max_iter,
                         (tol_rel, tol_abs), None, kwargs, "semirelaxed_gromov_wasserstein2",
                         "srgw_dist")
    return _finish(T, lg, "srgw_dist", log, True)


def semirelaxed_fused_gromov_wasserstein(M, C1, C2, p=None, loss_fun="square_loss",
                                         symmetric=None, alpha=0.5, G0=None, log=False,
                                         max_iter=1e4, tol_rel=1e-9, tol_abs=1e-9,
                                         random_state=0, **kwargs):
    """The semi-relaxed fused GW coupling, as `ot.gromov.semirelaxed_fused_gromov_wasserstein`;
    `log["srfgw_dist"]`, `log["lin_loss"]`, `log["quad_loss"]`, `log["q"]`."""
    del random_state
    _feature_cost(M, "semirelaxed_fused_gromov_wasserstein")
    T, lg = _semirelaxed(M, C1, C2, p, loss_fun, symmetric, alpha, G0, max_iter,
                         (tol_rel, tol_abs), None, kwargs,
                         "semirelaxed_fused_gromov_wasserstein", "srfgw_dist")
    return _finish(T, lg, "srfgw_dist", log, False)


def semirelaxed_fused_gromov_wasserstein2(M, C1, C2, p=None, loss_fun="square_loss",
                                          symmetric=None, alpha=0.5, G0=None, log=False,
                                          max_iter=1e4, tol_rel=1e-9, tol_abs=1e-9,
                                          random_state=0, **kwargs):
    """The semi-relaxed fused GW value, as
    `ot.gromov.semirelaxed_fused_gromov_wasserstein2`."""
    del random_state
    _feature_cost(M, "semirelaxed_fused_gromov_wasserstein2")
    T, lg = _semirelaxed(M, C1, C2, p, loss_fun, symmetric, alpha, G0, max_iter,
                         (tol_rel, tol_abs), None, kwargs,
                         "semirelaxed_fused_gromov_wasserstein2", "srfgw_dist")
    return _finish(T, lg, "srfgw_dist", log, True)


def _no_verbose(verbose, fname):
    if verbose:
        raise NotImplementedError(f"{fname}: verbose=True is not supported")


def entropic_semirelaxed_gromov_wasserstein(C1, C2, p=None, loss_fun="square_loss", epsilon=0.1,
                                            symmetric=None, G0=None, max_iter=1e4, tol=1e-9,
                                            log=False, verbose=False, random_state=0):
    """The entropic semi-relaxed GW coupling by mirror descent in the KL geometry, as
    `ot.gromov.entropic_semirelaxed_gromov_wasserstein`; `log["srgw_dist"]`, `log["q"]`."""
    fname = "entropic_semirelaxed_gromov_wasserstein"
    _no_verbose(verbose, fname)
    del random_state
    T, lg = _semirelaxed(None, C1, C2, p, loss_fun, symmetric, 1.0, G0, max_iter, tol, epsilon,
                         {}, fname, "srgw_dist")
    return _finish(T, lg, "srgw_dist", log, False)


def entropic_semirelaxed_gromov_wasserstein2(C1, C2, p=None, loss_fun="square_loss",
                                             epsilon=0.1, symmetric=None, G0=None, max_iter=1e4,
                                             tol=1e-9, log=False, verbose=False,
                                             random_state=0):
    """The entropic semi-relaxed GW value, as
    `ot.gromov.entropic_semirelaxed_gromov_wasserstein2`."""
    fname = "entropic_semirelaxed_gromov_wasserstein2"
    _no_verbose(verbose, fname)
    del random_state
    T, lg = _semirelaxed(None, C1, C2, p, loss_fun, symmetric, 1.0, G0, max_iter, tol, epsilon,
                         {}, fname, "srgw_dist")
    return _finish(T, lg, "srgw_dist", log, True)


def entropic_semirelaxed_fused_gromov_wasserstein(M, C1, C2, p=None, loss_fun="square_loss",
                                                  symmetric=None, epsilon=0.1, alpha=0.5,
                                                  G0=None, max_iter=1e4, tol=1e-9, log=False,
                                                  verbose=False, random_state=0):
    """The entropic semi-relaxed fused GW coupling, as
    `ot.gromov.entropic_semirelaxed_fused_gromov_wasserstein`; `log["srfgw_dist"]`,
    `log["lin_loss"]`, `log["quad_loss"]`, `log["q"]`."""
    fname = "entropic_semirelaxed_fused_gromov_wasserstein"
    _no_verbose(verbose, fname)
    _feature_cost(M, fname)
    del random_state
    T, lg = _semirelaxed(M, C1, C2, p, loss_fun, symmetric, alpha, G0, max_iter, tol, epsilon,
                         {}, fname, "srfgw_dist")
    return _finish(T, lg, "srfgw_dist", log, False)


def entropic_semirelaxed_fused_gromov_wasserstein2(M, C1, C2, p=None, loss_fun="square_loss",
                                                   symmetric=None, epsilon=0.1, alpha=0.5,
                                                   G0=None, max_iter=1e4, tol=1e-9, log=False,
                                                   verbose=False, random_state=0):
    """The entropic semi-relaxed fused GW value, as
    `ot.gromov.entropic_semirelaxed_fused_gromov_wasserstein2`."""
    fname = "entropic_semirelaxed_fused_gromov_wasserstein2"
    _no_verbose(verbose, fname)
    _feature_cost(M, fname)
    del random_state
    T, lg = _semirelaxed(M, C1, C2, p, loss_fun, symmetric, alpha, G0, max_iter, tol, epsilon,
                         {}, fname, "srfgw_dist")
    return _finish(T, lg, "srfgw_dist", log, True)


def _pot_lowrank_start(ns, nt, a, b, rank, seed_init):
    """POT's random start of low-rank GW (`_init_lr_sinkhorn(init="random")`): the same draws
    from `RandomState(seed_init)`, so the solve follows POT's iterates to rounding."""
    rng = np.random.RandomState(seed_init) if seed_init is not None else np.random.RandomState()
    g = np.abs(rng.randn(rank)) + 1
    g = g / g.sum()
    Q = np.abs(rng.randn(ns, rank)) + 1
    Q = Q * (a / Q.sum(axis=1))[:, None]
    R = np.abs(rng.randn(nt, rank)) + 1
    R = R * (b / R.sum(axis=1))[:, None]
    return Q, R, g


def lowrank_gromov_wasserstein_samples(X_s, X_t, a=None, b=None, reg=0, rank=None, alpha=1e-10,
                                       gamma_init="rescale", rescale_cost=True,
                                       cost_factorized_Xs=None, cost_factorized_Xt=None,
                                       stopThr=1e-4, numItermax=1000, stopThr_dykstra=1e-3,
                                       numItermax_dykstra=10000, seed_init=49, warn=True,
                                       warn_dykstra=False, log=False):
    """Low-rank GW between the point clouds `X_s` (`ns x d1`) and `X_t` (`nt x d2`) with their
    squared Euclidean distances as structures, as `ot.gromov.lowrank_gromov_wasserstein_samples`
    (Scetbon, Peyré and Cuturi 2022). Returns `(Q, R, g)`, the plan being
    `Q diag(1/g) R^T`, or `(Q, R, g, log)`.

    The start is POT's random one from `seed_init`, so the result is POT's to rounding; memory
    and time per iteration are linear in `ns + nt` for a fixed `rank` (nothing `ns x nt` is
    formed). Unlike POT, a `rank` above `min(ns, nt)` is refused rather than lowered. `log`
    holds `value` and `value_quad` (with the entropy term when `reg > 0`, without), the
    square-loss GW objective of the returned plan `Q diag(1/g) R^T`: POT's figures differ from
    them by up to about `stopThr_dykstra` in relative terms, because POT puts `a` and `b` in
    the objective's constant term (the plan's marginals are within `stopThr_dykstra` of them)
    and the `g` of the step before last in one factor. Also `value_unscaled` (`value_quad` on
    the squared distances as given, without `rescale_cost`'s factors), `n_iter`, `converged`
    and `dykstra_unconverged`; POT's `lazy_plan` is not built. `cost_factorized_Xs` /
    `cost_factorized_Xt` are not supported.
    """
    fname = "lowrank_gromov_wasserstein_samples"
    if cost_factorized_Xs is not None or cost_factorized_Xt is not None:
        raise NotImplementedError(
            f"{fname}: cost_factorized_Xs / cost_factorized_Xt are not supported; unioma "
            "factorises the squared Euclidean costs of X_s and X_t itself"
        )
    xs, xt = as_float(X_s, "X_s", ndim=2), as_float(X_t, "X_t", ndim=2)
    ns, nt = xs.shape[0], xt.shape[0]
    for name, x in (("X_s", xs), ("X_t", xt)):
        if x.shape[0] == 0 or x.shape[1] == 0:
            raise ValueError(f"{fname}: {name} is empty, shape {x.shape}")
    # The marginals and the solver's copies of the clouds, before any is made (the start's
    # factors are counted once the rank is known).
    _unioma._check_memory(
        f"{fname} of {ns} and {nt} points", 8.0 * (2 * (ns + nt) + 2.0 * (xs.size + xt.size))
    )
    a_ = opt_float(a, "a", ndim=1)
    b_ = opt_float(b, "b", ndim=1)
    if rank is None:
        r = min(ns, nt)
    else:
        r = count(rank, "rank")
        if r > min(ns, nt):
            raise ValueError(f"rank must be in 1..={min(ns, nt)} (min(ns, nt)), got {r}")
    if isinstance(gamma_init, str) and gamma_init not in ("rescale", "theory"):
        raise NotImplementedError(f'Not implemented gamma_init="{gamma_init}"')
    seed = None if seed_init is None else int(seed_init)
    pa = np.full(ns, 1.0 / ns) if a_ is None else np.asarray(a_, dtype=np.float64)
    pb = np.full(nt, 1.0 / nt) if b_ is None else np.asarray(b_, dtype=np.float64)
    start = None
    if pa.shape == (ns,) and pb.shape == (nt,) and ns > 0 and nt > 0:
        _unioma._check_memory(
            f"{fname} of {ns} and {nt} points at rank {r}",
            8.0 * ((ns + nt) * (r * 12 + 4) + 2.0 * (xs.size + xt.size)),
        )
        start = _pot_lowrank_start(ns, nt, pa, pb, r, seed)
    q0, r0, g0 = start if start is not None else (None, None, None)
    Q, R, g, value, value_quad, value_unscaled, n_iter, converged, unconverged = (
        _unioma.lowrank_gw(
            xs, xt, a_, b_, r, real(reg, "reg"), real(alpha, "alpha"), str(gamma_init),
            bool(rescale_cost), real(stopThr, "stopThr"), count(numItermax, "numItermax"),
            real(stopThr_dykstra, "stopThr_dykstra"),
            count(numItermax_dykstra, "numItermax_dykstra"), 49 if seed is None else seed,
            q0, r0, g0,
        )
    )
    if warn and not converged:
        warnings.warn(
            "Low Rank GW did not converge. You might want to increase the number of "
            "iterations `numItermax` "
        )
    if warn_dykstra and unconverged:
        warnings.warn(f"Dykstra did not converge in {unconverged} projection(s)")
    Q, R, g = (plan_like(x, X_s) for x in (Q, R, g))
    if not log:
        return Q, R, g
    lg = {
        "value": _value_like(value, X_s, False),
        "value_quad": _value_like(value_quad, X_s, False),
        "value_unscaled": _value_like(value_unscaled, X_s, False),
        "n_iter": n_iter,
        "converged": converged,
        "dykstra_unconverged": unconverged,
    }
    return Q, R, g, lg


def _random_state(random_state: Any) -> np.random.RandomState:
    """The stream POT draws from for `random_state` (None: NumPy's global one)."""
    if random_state is None:
        return np.random.mtrand._rand
    if isinstance(random_state, (int, np.integer)) and not isinstance(random_state, bool):
        return np.random.RandomState(random_state)
    if isinstance(random_state, np.random.RandomState):
        return random_state
    raise ValueError(f"{random_state!r} cannot be used to seed a numpy.random.RandomState")


def _sq_distances(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances between the rows of `x` and `y` (POT's `ot.dist`)."""
    xx, yy = (x * x).sum(axis=1), (y * y).sum(axis=1)
    return np.maximum(xx[:, None] + yy[None, :] - 2.0 * x @ y.T, 0.0)


def _pot_random_structure(N: int, random_state: Any) -> np.ndarray:
    """POT's random barycenter structure: squared distances of `N` Gaussian points in the
    plane, from the same random stream."""
    x = _random_state(random_state).randn(N, 2)
    return _sq_distances(x, x)


def _pot_random_init(N: int, random_state: Any) -> np.ndarray:
    """`gromov_barycenters`' start for `init_C=None`: POT's random structure divided by its
    maximum."""
    c = _pot_random_structure(N, random_state)
    top = c.max()
    # One point (or points that coincide): every distance is 0, and so is the start.
    return c / top if top > 0 else c


def _barycenter_options(fname: str, stop_criterion: str, armijo: bool, verbose: bool) -> None:
    """The options the barycenters share: POT's stopping rules, no Armijo search, no prints."""
    if stop_criterion not in ["barycenter", "loss"]:
        raise ValueError(
            f"Unknown `stop_criterion='{stop_criterion}'`. Use one of: {{'barycenter', 'loss'}}."
        )
    if armijo:
        raise NotImplementedError(f"{fname}: armijo=True is not supported")
    if verbose:
        raise NotImplementedError(f"{fname}: verbose=True is not supported")


def _input_marginals(ps: Optional[Sequence[ArrayLike]]) -> Optional[List[np.ndarray]]:
    """The inputs' marginals `ps` of a barycenter as 1-d arrays (`None`: uniform)."""
    if ps is None:
        return None
    if len(ps) > 0 and isinstance(ps[0], list):
        raise ValueError(
            "Deprecated feature in POT 0.9.4: weights ps[i] are lists and should be arrays "
            "from a supported backend (e.g numpy)."
        )
    return [as_float(x, f"ps[{i}]", ndim=1) for i, x in enumerate(ps)]


def _barycenter_weights(lambdas: Optional[Sequence[float]], count_: int) -> List[float]:
    return [1.0 / count_] * count_ if lambdas is None else [real(w, "lambdas") for w in lambdas]


def gromov_barycenters(
    N: int,
    Cs: Sequence[ArrayLike],
    ps: Optional[Sequence[ArrayLike]] = None,
    p: Optional[ArrayLike] = None,
    lambdas: Optional[Sequence[float]] = None,
    loss_fun: str = "square_loss",
    symmetric: bool = True,
    armijo: bool = False,
    max_iter: Union[int, float] = 1000,
    tol: float = 1e-9,
    stop_criterion: str = "barycenter",
    warmstartT: bool = False,
    verbose: bool = False,
    log: bool = False,
    init_C: Optional[ArrayLike] = None,
    random_state: Any = None,
    threads: Optional[int] = None,
    **kwargs: Any,
):
    """The weighted GW barycenter of `Cs` with `N` points, as `ot.gromov.gromov_barycenters`
    (block coordinate descent: couplings from `p psᵀ` each iteration, or warm with
    `warmstartT=True`, then the closed-form update). The barycenter marginal `p` must be
    uniform. Stops when the weighted objective decreases by less than `tol` relatively
    (unioma's rule, for either `stop_criterion`). Returns `C`, or `(C, log)` with `log["T"]`
    (couplings at the returned `C`), `log["p"]`, `log["gw_dists"]`, `log["objective"]`,
    `log["n_iter"]`, `log["converged"]`. `threads` (unioma's) spreads the inputs' couplings."""
    no_extra("gromov_barycenters", kwargs)
    _barycenter_options("gromov_barycenters", stop_criterion, armijo, verbose)
    check_symmetric(symmetric)
    loss = check_loss(loss_fun)
    N = count(N, "N")
    if len(Cs) == 0:
        raise ValueError("Cs is empty")
    if isinstance(Cs[0], list):
        raise ValueError(
            "Deprecated feature in POT 0.9.4: structures Cs[i] are lists and should be arrays "
            "from a supported backend (e.g numpy)."
        )
    cs = [as_float(c, f"Cs[{i}]") for i, c in enumerate(Cs)]
    pss = _input_marginals(ps)
    if p is not None:
        pb = as_float(p, "p", ndim=1)
        if pb.shape != (N,) or not np.allclose(pb, 1.0 / N, rtol=0, atol=1e-12):
            raise NotImplementedError(
                "gromov_barycenters: only the uniform barycenter marginal p is supported"
            )
    weights = _barycenter_weights(lambdas, len(cs))
    if init_C is None:
        # The random start is drawn here, before the barycenter's own check of its size.
        _unioma._check_memory(f"gromov_barycenters of size {N}", 8.0 * 4 * N * N)
    init = _pot_random_init(N, random_state) if init_C is None else as_float(init_C, "init_C")
    C, objective, values, couplings, n_iter, converged = _unioma.barycenter(
        cs,
        pss,
        weights,
        N,
        init,
        loss,
        count(max_iter, "max_iter"),
        real(tol, "tol"),
        bool(warmstartT),
        None if threads is None else count(threads, "threads"),
    )
    if not log:
        return C
    lg: Dict[str, Any] = {
        "T": couplings,
        "p": np.full(N, 1.0 / N),
        "gw_dists": values,
        "objective": objective,
        "n_iter": n_iter,
        "converged": converged,
    }
    return C, lg


def fgw_barycenters(
    N: int,
    Ys: Sequence[ArrayLike],
    Cs: Sequence[ArrayLike],
    ps: Optional[Sequence[ArrayLike]] = None,
    lambdas: Optional[Sequence[float]] = None,
    alpha: float = 0.5,
    fixed_structure: bool = False,
    fixed_features: bool = False,
    p: Optional[ArrayLike] = None,
    loss_fun: str = "square_loss",
    armijo: bool = False,
    symmetric: bool = True,
    max_iter: Union[int, float] = 100,
    tol: float = 1e-9,
    stop_criterion: str = "barycenter",
    warmstartT: bool = False,
    verbose: bool = False,
    log: bool = False,
    init_C: Optional[ArrayLike] = None,
    init_X: Optional[ArrayLike] = None,
    random_state: Any = None,
    **kwargs: Any,
):
    """The fused GW barycenter `(X, C)` of the attributed structures `(Ys[s], Cs[s], ps[s])`
    with `N` nodes, as `ot.gromov.fgw_barycenters` (Vayer et al. 2019): POT's rounds (fused
    couplings from `p p_sᵀ`, or warm with `warmstartT=True`, at most `max_iter` Frank–Wolfe
    iterations each with POT's tolerances; then the feature and structure updates), its
    stopping rules and its starts (`init_C=None`: POT's random structure from `random_state`,
    `init_X=None`: zeros), so from the same start the result is POT's to rounding. Returns
    `(X, C)` or `(X, C, log)` with `log["T"]`, `log["p"]`, `log["Ms"]` and `err_feature` /
    `err_structure` (or `loss` / `err_rel_loss` with `stop_criterion="loss"`); POT's
    per-round couplings `Ts_iter` are not kept."""
    no_extra("fgw_barycenters", kwargs)
    _barycenter_options("fgw_barycenters", stop_criterion, armijo, verbose)
    loss = check_loss(loss_fun)
    N = count(N, "N")
    if len(Cs) == 0 or len(Ys) == 0:
        raise ValueError("Cs and Ys must not be empty")
    if isinstance(Cs[0], list) or isinstance(Ys[0], list):
        raise ValueError(
            "Deprecated feature in POT 0.9.4: structures Cs[i] and/or features Ys[i] are lists and "
            "should be arrays from a supported backend (e.g numpy)."
        )
    cs = [as_float(c, f"Cs[{i}]", ndim=2) for i, c in enumerate(Cs)]
    ys = [as_float(y, f"Ys[{i}]", ndim=2) for i, y in enumerate(Ys)]
    pss = _input_marginals(ps)
    pb = None if p is None else as_float(p, "p", ndim=1)
    weights = _barycenter_weights(lambdas, len(cs))
    if fixed_structure and init_C is None:
        raise ValueError("If C is fixed it must be provided in init_C")
    if fixed_features and init_X is None:
        raise ValueError("If X is fixed it must be provided in init_X")
    # The starts are made here, before the barycenter's own check of its size.
    _unioma._check_memory(f"fgw_barycenters of size {N}", 8.0 * (4 * N * N + 2 * N * ys[0].shape[1]))
    if init_C is None:
        C0 = _pot_random_structure(N, random_state)
    else:
        C0 = as_float(init_C, "init_C", ndim=2)
    X0 = np.zeros((N, ys[0].shape[1])) if init_X is None else as_float(init_X, "init_X", ndim=2)
    X, C, T, _values, errors, losses, _n_iter, _converged = _unioma.fgw_barycenter(
        cs, ys, pss, weights, pb, np.ascontiguousarray(C0), np.ascontiguousarray(X0),
        real(alpha, "alpha"), loss, check_symmetric(symmetric), count(max_iter, "max_iter"),
        real(tol, "tol"), stop_criterion, bool(warmstartT), bool(fixed_structure),
        bool(fixed_features),
    )
    if not log:
        return X, C
    lg: Dict[str, Any] = {
        "T": T,
        "p": np.full(N, 1.0 / N) if pb is None else pb,
        "Ms": [_sq_distances(X, y) for y in ys],
    }
    if stop_criterion == "barycenter":
        lg["err_feature"] = [e[0] for e in errors]
        lg["err_structure"] = [e[1] for e in errors]
    else:
        prev = [1e15] + losses[:-1]
        lg["loss"] = list(losses)
        lg["err_rel_loss"] = [abs(c - q) / q if q != 0 else float("nan") for c, q in zip(losses, prev)]
    return X, C, lg


def gw_pairwise(
    Cs: Sequence[ArrayLike],
    ps: Optional[Sequence[Optional[ArrayLike]]] = None,
    threads: Optional[int] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
) -> np.ndarray:
    """All-pairs GW values of the structures `Cs` (`len(Cs) x len(Cs)`, symmetric, zero
    diagonal): `D[i, j] = gromov_wasserstein2(Cs[i], Cs[j], ps[i], ps[j])` solved once per
    unordered pair `i < j` across `threads` threads (default: all cores)."""
    cs = [as_float(c, f"Cs[{i}]") for i, c in enumerate(Cs)]
    pss = None if ps is None else [opt_float(x, f"ps[{i}]") for i, x in enumerate(ps)]
    return _unioma.gw_pairwise(
        cs,
        pss,
        check_loss(loss_fun),
        check_symmetric(symmetric),
        count(max_iter, "max_iter"),
        real(tol_rel, "tol_rel"),
        real(tol_abs, "tol_abs"),
        None if threads is None else count(threads, "threads"),
    )


def gw_batch(
    pairs: Sequence[Tuple[ArrayLike, ...]],
    threads: Optional[int] = None,
    loss_fun: str = "square_loss",
    symmetric: Optional[bool] = None,
    max_iter: Union[int, float] = 1e4,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    return_plans: bool = False,
) -> Union[np.ndarray, Tuple[np.ndarray, List[np.ndarray]]]:
    """GW of every `(C1, C2)` or `(C1, C2, p, q)` in `pairs` across `threads` threads.
    Returns the values (an array in input order), and the plans too with `return_plans`."""
    items = []
    for k, pr in enumerate(pairs):
        if not isinstance(pr, (tuple, list)) or len(pr) not in (2, 4):
            raise ValueError(f"pairs[{k}] must be a tuple (C1, C2) or (C1, C2, p, q)")
        conv = [as_float(pr[0], f"pairs[{k}] C1"), as_float(pr[1], f"pairs[{k}] C2")]
        if len(pr) == 4:
            conv += [opt_float(pr[2], f"pairs[{k}] p"), opt_float(pr[3], f"pairs[{k}] q")]
        items.append(tuple(conv))
    out = _unioma.gw_batch(
        items,
        check_loss(loss_fun),
        check_symmetric(symmetric),
        count(max_iter, "max_iter"),
        real(tol_rel, "tol_rel"),
        real(tol_abs, "tol_abs"),
        None if threads is None else count(threads, "threads"),
    )
    values = np.array([v for v, _ in out], dtype=np.float64)
    if return_plans:
        return values, [t for _, t in out]
    return values
