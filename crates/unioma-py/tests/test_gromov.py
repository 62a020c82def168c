"""unioma.gromov against POT 0.9.7.post1: values, marginals, conventions, validation."""

import subprocess
import sys
import threading
import time
import warnings

import numpy as np
import ot
import pytest

import unioma
from unioma import _unioma, gromov
from conftest import ENTROPIC_CASES, EXACT_CASES, Case, distances, gw_objective, marginal

TOL = 1e-9


def assert_marginals(T, p, q, atol=1e-9):
    np.testing.assert_allclose(T.sum(axis=1), p, rtol=0, atol=atol)
    np.testing.assert_allclose(T.sum(axis=0), q, rtol=0, atol=atol)
    assert (T >= 0).all()


# --- shipped POT fixtures --------------------------------------------------------------------


@pytest.mark.parametrize("name", EXACT_CASES)
def test_exact_fixture_value_at_most_pot(name):
    c = Case(name)
    loss = c.expected["loss"]
    T, log = gromov.gromov_wasserstein(c["C1"], c["C2"], c["p"], c["q"], loss_fun=loss, log=True)
    assert log["gw_dist"] <= c.expected["gw"] + TOL
    if "gw_expected_max" in c.expected:
        assert abs(log["gw_dist"]) <= c.expected["gw_expected_max"]
    assert_marginals(T, c["p"], c["q"])
    # The reported value is the objective of the returned plan, by POT's own evaluation.
    assert abs(gw_objective(c["C1"], c["C2"], T, loss) - log["gw_dist"]) <= 1e-12
    # gromov_wasserstein2 reports the same value.
    assert gromov.gromov_wasserstein2(c["C1"], c["C2"], c["p"], c["q"], loss_fun=loss) == log["gw_dist"]


@pytest.mark.parametrize("name", [n for n in EXACT_CASES if Case(n).has("grad_C1_at_pot_plan")])
def test_fixture_gradient_at_pot_plan(name):
    c = Case(name)
    v, g1, g2 = _unioma.fixed_plan_gradients(c["C1"], c["C2"], c["plan_pot"])
    np.testing.assert_allclose(g1, c["grad_C1_at_pot_plan"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(g2, c["grad_C2_at_pot_plan"], rtol=0, atol=1e-12)
    assert abs(v - gw_objective(c["C1"], c["C2"], c["plan_pot"])) <= 1e-12


@pytest.mark.parametrize("name", ENTROPIC_CASES)
def test_entropic_fixture_value_at_most_pot(name):
    c = Case(name)
    eps = c.expected["epsilon"]
    T, log = gromov.entropic_gromov_wasserstein(
        c["C1"], c["C2"], c["p"], c["q"], epsilon=eps, log=True
    )
    assert log["gw_dist"] <= c.expected["gw_of_plan"] + TOL
    assert_marginals(T, c["p"], c["q"])
    assert abs(gw_objective(c["C1"], c["C2"], T) - log["gw_dist"]) <= 1e-12
    v2, log2 = gromov.entropic_gromov_wasserstein2(
        c["C1"], c["C2"], c["p"], c["q"], epsilon=eps, log=True
    )
    assert v2 == log["gw_dist"] and np.array_equal(log2["T"], T)


def test_barycenter_fixture_objective_at_most_pot():
    c = Case("barycenter_3x_16")
    e = c.expected
    Cs = [c[f"Cs_{i}"] for i in range(3)]
    ps = [c[f"ps_{i}"] for i in range(3)]
    C, log = gromov.gromov_barycenters(
        e["size"], Cs, ps=ps, lambdas=e["weights"], init_C=c["init"], max_iter=10, log=True
    )
    assert C.shape == (e["size"], e["size"])
    np.testing.assert_allclose(C, C.T, rtol=0, atol=1e-12)
    assert log["objective"] <= e["objective_weighted_gw"] + 1e-6
    assert abs(sum(w * v for w, v in zip(e["weights"], log["gw_dists"])) - log["objective"]) < 1e-12
    for T, p_s, C_s, v in zip(log["T"], ps, Cs, log["gw_dists"]):
        assert_marginals(T, np.full(e["size"], 1 / e["size"]), p_s)
        assert abs(gw_objective(C, C_s, T) - v) <= 1e-12


# --- random cases against live POT --------------------------------------------------------------


def random_problem(seed):
    rng = np.random.default_rng(seed)
    n1, n2 = rng.integers(5, 40, size=2)
    C1, C2 = distances(rng, n1), distances(rng, n2, d=3)
    kind = seed % 4
    p = q = None
    if kind in (1, 3):
        p, q = marginal(rng, n1), marginal(rng, n2)
    if kind == 2:  # asymmetric structures
        C1 = C1 + 0.3 * rng.random((n1, n1))
        C2 = C2 + 0.3 * rng.random((n2, n2))
    return C1, C2, p, q


@pytest.mark.parametrize("seed", range(24))
def test_random_exact_at_most_pot(seed):
    C1, C2, p, q = random_problem(seed)
    loss = "kl_loss" if seed % 4 == 3 else "square_loss"
    if loss == "kl_loss":
        C1, C2 = C1 + 0.05, C2 + 0.05
    vp = float(ot.gromov.gromov_wasserstein2(C1, C2, p, q, loss_fun=loss))
    T, log = gromov.gromov_wasserstein(C1, C2, p, q, loss_fun=loss, log=True)
    assert log["gw_dist"] <= vp + TOL, (log["gw_dist"], vp)
    pp = np.full(len(C1), 1 / len(C1)) if p is None else p
    qq = np.full(len(C2), 1 / len(C2)) if q is None else q
    assert_marginals(T, pp, qq)
    assert abs(gw_objective(C1, C2, T, loss) - log["gw_dist"]) <= 1e-12


@pytest.mark.parametrize("seed", range(10))
def test_random_entropic_pgd_at_most_pot(seed):
    C1, C2, p, q = random_problem(100 + 4 * seed + 1)  # symmetric, non-uniform
    eps = [0.1, 0.05][seed % 2]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # POT's Sinkhorn warns when it hits its cap
        vp = float(ot.gromov.entropic_gromov_wasserstein2(C1, C2, p, q, epsilon=eps))
    T, log = gromov.entropic_gromov_wasserstein(C1, C2, p, q, epsilon=eps, log=True)
    assert log["gw_dist"] <= vp + TOL, (log["gw_dist"], vp)
    assert_marginals(T, p, q)


def test_entropic_ppa_close_to_pot():
    # PPA converges slowly: both stop at max_iter on different trajectories, so unioma's value
    # is compared within a relative tolerance, not as <= POT (see the support table).
    rng = np.random.default_rng(7)
    C1, C2 = distances(rng, 12), distances(rng, 15)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vp = float(ot.gromov.entropic_gromov_wasserstein2(C1, C2, epsilon=0.1, solver="PPA", max_iter=200))
    T, log = gromov.entropic_gromov_wasserstein(C1, C2, epsilon=0.1, solver="PPA", max_iter=200, log=True)
    assert abs(log["gw_dist"] - vp) <= 1e-3 * abs(vp)
    assert_marginals(T, np.full(12, 1 / 12), np.full(15, 1 / 15))


@pytest.mark.parametrize("seed", range(4))
def test_random_barycenter_at_most_pot(seed):
    rng = np.random.default_rng(50 + seed)
    Cs = [distances(rng, int(rng.integers(8, 16))) for _ in range(3)]
    lam = [0.5, 0.3, 0.2]
    N = 10
    Cp = ot.gromov.gromov_barycenters(N, Cs, lambdas=lam, max_iter=10, random_state=seed)
    pot_obj = sum(w * float(ot.gromov.gromov_wasserstein2(Cp, X)) for w, X in zip(lam, Cs))
    C, log = gromov.gromov_barycenters(N, Cs, lambdas=lam, max_iter=10, random_state=seed, log=True)
    assert log["objective"] <= pot_obj + TOL
    # Also when POT's own evaluation of GW(C, C_s) from p qᵀ is used for unioma's C.
    ours_by_pot = [float(ot.gromov.gromov_wasserstein2(C, X)) for X in Cs]
    assert all(v <= vp + TOL for v, vp in zip(log["gw_dists"], ours_by_pot))


def test_barycenter_random_start_is_pots():
    for seed in (0, 3, np.random.RandomState(5)):
        rs = ot.utils.check_random_state(seed if not isinstance(seed, np.random.RandomState) else np.random.RandomState(5))
        x = rs.randn(9, 2)
        want = ot.dist(x, x)
        want /= want.max()
        got = gromov._pot_random_init(9, seed)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_barycenter_warmstart_and_uniform_p():
    rng = np.random.default_rng(3)
    Cs = [distances(rng, 9), distances(rng, 11)]
    C1 = gromov.gromov_barycenters(8, Cs, p=np.full(8, 1 / 8), random_state=1)
    C2 = gromov.gromov_barycenters(8, Cs, random_state=1)
    np.testing.assert_array_equal(C1, C2)
    Cw, log = gromov.gromov_barycenters(8, Cs, warmstartT=True, random_state=1, log=True)
    assert np.isfinite(Cw).all() and log["objective"] >= 0


# --- conventions --------------------------------------------------------------------------------


def test_return_types_match_pot():
    rng = np.random.default_rng(0)
    C1, C2 = distances(rng, 7), distances(rng, 9)
    for dt in (np.float64, np.float32):
        a, b = C1.astype(dt), C2.astype(dt)
        Tp = ot.gromov.gromov_wasserstein(a, b)
        Tu = gromov.gromov_wasserstein(a, b)
        assert type(Tu) is type(Tp) and Tu.dtype == Tp.dtype and Tu.shape == Tp.shape
        vp, vu = ot.gromov.gromov_wasserstein2(a, b), gromov.gromov_wasserstein2(a, b)
        assert type(vu) is type(vp)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # POT's Sinkhorn in float32 hits its cap
            vpe = ot.gromov.entropic_gromov_wasserstein2(a, b)
        vue = gromov.entropic_gromov_wasserstein2(a, b)
        assert type(vue) is type(vpe)
    T, log = gromov.gromov_wasserstein(C1, C2, log=True)
    assert {"gw_dist", "n_iter", "converged"} <= set(log) and log["converged"]
    v, log2 = gromov.gromov_wasserstein2(C1, C2, log=True)
    assert np.array_equal(log2["T"], T) and v == log["gw_dist"]


def test_integer_input_cast_like_pot():
    C = np.array([[0, 1, 2], [1, 0, 1], [2, 1, 0]])
    with pytest.warns(UserWarning, match="integers"):
        Tp = ot.gromov.gromov_wasserstein(C, C)
    with pytest.warns(UserWarning, match="integers"):
        Tu = gromov.gromov_wasserstein(C, C)
    assert Tu.dtype == Tp.dtype


def test_lists_are_accepted():
    C = [[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]]
    assert abs(gromov.gromov_wasserstein2(C, C)) < 1e-12


def test_memory_orders_and_dtypes_give_the_same_answer():
    rng = np.random.default_rng(1)
    C1, C2 = distances(rng, 30), distances(rng, 25)
    C1[0, 1] += 0.2  # asymmetric: the order of C1 matters
    want = gromov.gromov_wasserstein2(C1, C2)
    f1 = np.asfortranarray(C1)
    assert not f1.flags.c_contiguous
    assert gromov.gromov_wasserstein2(f1, np.asfortranarray(C2)) == want
    big = np.zeros((60, 60))
    big[::2, ::2] = C1
    strided = big[::2, ::2]
    assert not strided.flags.c_contiguous and not strided.flags.f_contiguous
    assert gromov.gromov_wasserstein2(strided, C2) == want
    # float64 in any order is read in place; float32 is converted once.
    assert _unioma._borrows(f1) and _unioma._borrows(strided) and not _unioma._borrows(C1.astype(np.float32))
    a32, b32 = C1.astype(np.float32), C2.astype(np.float32)
    v32 = gromov.gromov_wasserstein2(a32, b32)
    assert v32.dtype == np.float32
    v64 = gromov.gromov_wasserstein2(a32.astype(np.float64), b32.astype(np.float64))
    assert np.float32(v64) == v32


def test_g0_start():
    rng = np.random.default_rng(2)
    C1, C2 = distances(rng, 20), distances(rng, 20)
    Tp = ot.gromov.gromov_wasserstein(C1, C2)
    vp = gw_objective(C1, C2, Tp)
    v = gromov.gromov_wasserstein2(C1, C2, G0=Tp)
    assert v <= vp + TOL
    with pytest.raises(ValueError, match="initial plan"):
        gromov.gromov_wasserstein(C1, C2, G0=np.full((20, 20), 1.0 / 200))


# --- batched ------------------------------------------------------------------------------------


def test_gw_pairwise_matches_single_calls_and_pot():
    rng = np.random.default_rng(4)
    Cs = [distances(rng, int(rng.integers(6, 20))) for _ in range(7)]
    ps = [marginal(rng, len(c)) if i % 2 else None for i, c in enumerate(Cs)]
    D = gromov.gw_pairwise(Cs, ps)
    assert D.shape == (7, 7)
    np.testing.assert_array_equal(D, D.T)
    assert (np.diag(D) == 0).all()
    for i in range(7):
        for j in range(i + 1, 7):
            assert D[i, j] == gromov.gromov_wasserstein2(Cs[i], Cs[j], ps[i], ps[j])
            assert D[i, j] <= float(ot.gromov.gromov_wasserstein2(Cs[i], Cs[j], ps[i], ps[j])) + TOL
    np.testing.assert_array_equal(gromov.gw_pairwise(Cs, ps, threads=1), D)
    np.testing.assert_array_equal(gromov.gw_pairwise(Cs, ps, threads=3), D)


def test_gw_batch():
    rng = np.random.default_rng(5)
    pairs = []
    for k in range(9):
        a, b = distances(rng, 8 + k), distances(rng, 12)
        pairs.append((a, b) if k % 2 else (a, b, marginal(rng, 8 + k), marginal(rng, 12)))
    vals, plans = gromov.gw_batch(pairs, threads=2, return_plans=True)
    assert vals.shape == (9,)
    for (pr, v, T) in zip(pairs, vals, plans):
        T1, log = gromov.gromov_wasserstein(*pr, log=True)
        assert v == log["gw_dist"]
        np.testing.assert_array_equal(T, T1)
    np.testing.assert_array_equal(gromov.gw_batch(pairs), vals)
    with pytest.raises(ValueError, match=r"pairs\[1\]"):
        gromov.gw_batch([pairs[0], (pairs[0][0],)])
    with pytest.raises(ValueError, match=r"pairs\[0\]"):
        gromov.gw_batch([(np.ones((3, 2)), np.eye(3))])


# --- validation: POT raises, unioma raises a ValueError/TypeError naming the problem ------------

E3 = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 1.0], [2.0, 1.0, 0.0]])
BAD = {
    "non-square C1": (dict(C1=np.ones((3, 4)), C2=E3), "square"),
    "p wrong length": (dict(C1=E3, C2=E3, p=np.full(4, 0.25)), "p has length 4"),
    "q wrong length": (dict(C1=E3, C2=E3, q=np.full(2, 0.5)), "q has length 2"),
    "p not normalised": (dict(C1=E3, C2=E3, p=np.array([0.5, 0.5, 0.5])), "sums to"),
    "unknown loss": (dict(C1=E3, C2=E3, loss_fun="l1_loss"), "loss_fun"),
    "G0 wrong marginals": (dict(C1=E3, C2=E3, G0=np.eye(3) / 2), "initial plan"),
    "G0 wrong shape": (dict(C1=E3, C2=E3, G0=np.full((3, 2), 1 / 6)), "plan has shape"),
    "C1 3-d": (dict(C1=np.ones((2, 2, 2)), C2=E3), "2-d"),
}


@pytest.mark.parametrize("what", sorted(BAD))
def test_validation_like_pot(what):
    kw, msg = BAD[what]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(Exception):
            ot.gromov.gromov_wasserstein2(**kw)
    with pytest.raises((ValueError, TypeError), match=msg):
        gromov.gromov_wasserstein2(**kw)


def test_validation_beyond_pot():
    # Where POT returns garbage (NaN or a plan for infeasible marginals), unioma refuses.
    with pytest.raises(ValueError, match="non-finite"):
        gromov.gromov_wasserstein(np.array([[0.0, np.nan], [np.nan, 0.0]]), np.eye(2))
    with pytest.raises(ValueError, match="masses must be positive"):
        gromov.gromov_wasserstein(E3, E3, p=np.array([1.5, -0.5, 0.0]))
    with pytest.raises(ValueError, match="kl loss"):
        gromov.gromov_wasserstein(E3, E3, loss_fun="kl_loss")
    with pytest.raises(ValueError, match="empty"):
        gromov.gromov_wasserstein(np.zeros((0, 0)), E3)
    with pytest.raises(ValueError, match="max_iter"):
        gromov.gromov_wasserstein(E3, E3, max_iter=0)
    with pytest.raises(ValueError, match="epsilon"):
        gromov.entropic_gromov_wasserstein(E3, E3, epsilon=0.0)
    with pytest.raises(ValueError, match="solver"):
        gromov.entropic_gromov_wasserstein(E3, E3, solver="BAPG")
    with pytest.raises(ValueError, match="stop_criterion"):
        gromov.gromov_barycenters(3, [E3], stop_criterion="x")
    with pytest.raises(ValueError, match="symmetric"):
        gromov.gromov_wasserstein(E3 + np.triu(np.ones((3, 3))), E3, symmetric=True)
    with pytest.raises(TypeError, match="dtype"):
        gromov.gromov_wasserstein(np.array([["a"]]), E3)
    with pytest.raises(ValueError, match="threads"):
        gromov.gw_pairwise([E3, E3], threads=0)


@pytest.mark.parametrize(
    "call",
    [
        lambda: gromov.gromov_wasserstein(E3, E3, armijo=True),
        lambda: gromov.gromov_wasserstein2(E3, E3, numItermax=5),
        lambda: gromov.entropic_gromov_wasserstein(E3, E3, verbose=True),
        lambda: gromov.entropic_gromov_wasserstein2(E3, E3, stopThr=1e-3),
        lambda: gromov.gromov_barycenters(3, [E3], p=np.array([0.2, 0.3, 0.5])),
        lambda: gromov.gromov_barycenters(3, [E3], armijo=True),
    ],
)
def test_unsupported_arguments_raise(call):
    with pytest.raises(NotImplementedError):
        call()


def test_other_backends_raise_not_implemented():
    torch = pytest.importorskip("torch")
    with pytest.raises(NotImplementedError, match="torch"):
        gromov.gromov_wasserstein(torch.tensor(E3), torch.tensor(E3))


# --- the interpreter survives, the GIL is released ------------------------------------------------


def test_errors_never_crash_the_interpreter():
    script = r"""
import numpy as np
from unioma import gromov, kernels, _unioma
bad = [
    lambda: gromov.gromov_wasserstein(np.full((4, 4), 1e200), np.eye(4)),
    lambda: gromov.gromov_wasserstein(np.eye(3), np.eye(3), p=np.full(3, np.inf)),
    lambda: gromov.gromov_wasserstein("x", np.eye(3)),
    lambda: gromov.gromov_wasserstein(np.eye(3), None),
    lambda: gromov.entropic_gromov_wasserstein(np.eye(3), np.eye(3), epsilon=-1.0),
    lambda: gromov.gromov_barycenters(0, [np.eye(3)]),
    lambda: gromov.gromov_barycenters(3, [np.eye(3)], lambdas=[2.0]),
    lambda: gromov.gw_batch([(np.eye(2), np.eye(3), np.ones(5), None)]),
    lambda: gromov.gw_pairwise([np.ones((2, 3))]),
    lambda: _unioma.gw(np.eye(3), np.eye(3), None, None, "square_loss", None, 10, -1.0, 0.0, None),
    lambda: kernels.rbf(np.ones((5, 2))),
    lambda: kernels.knn_overlap(np.eye(3), np.eye(3), k=3),
    lambda: kernels.Tck().fit(np.full((3, 8, 1), np.nan)),
    lambda: kernels.Tck.from_json("{}"),
]
for i, f in enumerate(bad):
    try:
        f()
        print(i, "returned")
    except (ValueError, TypeError, NotImplementedError) as e:
        print(i, type(e).__name__, e)
print("survived")
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert lines[-1] == "survived"
    # Every bad call raised a Python exception (none returned, none was a panic).
    assert not [l for l in lines[:-1] if l.split()[1] == "returned"], r.stdout
    assert len(lines) == 15


def test_gil_is_released_during_solves():
    rng = np.random.default_rng(6)
    Cs = [distances(rng, 200) for _ in range(10)]
    ticks = 0
    done = threading.Event()

    def work():
        gromov.gw_pairwise(Cs, threads=1)
        done.set()

    t = threading.Thread(target=work)
    start = time.perf_counter()
    t.start()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    t.join()
    elapsed = time.perf_counter() - start
    # A thread holding the GIL for the whole solve would leave this loop a handful of ticks.
    assert elapsed > 0.05 and ticks >= 0.25 * elapsed / 0.0011, (ticks, elapsed)


def test_version():
    assert unioma.__version__ == "0.1.0"


def test_sizes_past_the_memory_budget_and_absurd_thread_counts_are_refused():
    # A broadcast view costs nothing to pass but everything to copy: refused, not attempted
    # (a failed allocation would abort the interpreter).
    big = np.broadcast_to(np.float64(1.0), (60000, 60000))
    small = np.ones((2, 2))
    for call in (
        lambda: gromov.gromov_wasserstein2(big, small),
        lambda: gromov.entropic_gromov_wasserstein2(big, small),
        lambda: gromov.semirelaxed_gromov_wasserstein2(big, small),
        lambda: gromov.gw_pairwise([big, small]),
        lambda: gromov.gromov_barycenters(40000, [small]),
        lambda: gromov.fgw_barycenters(40000, [np.ones((2, 2))], [small]),
        lambda: gromov.lowrank_gromov_wasserstein_samples(
            np.broadcast_to(np.float64(1.0), (10**9, 2)), np.ones((5, 2))
        ),
    ):
        with pytest.raises(ValueError, match="memory budget"):
            call()
    c = np.random.default_rng(0).random((4, 4))
    c = c + c.T
    with pytest.raises(ValueError, match="threads must be at most"):
        gromov.gw_pairwise([c, c, c], threads=10**6)


def test_degenerate_calls_are_answered_or_refused_by_name():
    rng = np.random.default_rng(1)
    c, d = rng.random((5, 5)), rng.random((4, 4))
    c, d = c + c.T, d + d.T
    # One point (its random start all zeros): the weighted mean of every entry.
    one = gromov.gromov_barycenters(1, [c, d], random_state=0)
    assert one.shape == (1, 1) and np.isclose(one[0, 0], (c.mean() + d.mean()) / 2, rtol=1e-12)
    for call in (
        gromov.semirelaxed_fused_gromov_wasserstein,
        gromov.semirelaxed_fused_gromov_wasserstein2,
        gromov.entropic_semirelaxed_fused_gromov_wasserstein,
        gromov.entropic_semirelaxed_fused_gromov_wasserstein2,
    ):
        with pytest.raises(TypeError, match="M .* is required"):
            call(None, c, d)
    with pytest.raises(ValueError, match="X_s is empty"):
        gromov.lowrank_gromov_wasserstein_samples(np.zeros((0, 3)), rng.random((5, 2)))
