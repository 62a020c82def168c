"""POT 0.9.7.post1 against unioma through Python, on the same inputs in one run:

  1. one exact GW call (`gromov_wasserstein2`) at N = 32 .. 512: `--instances` problems per N
     (N points in the plane against N points in 3-d, distances divided by their maximum, as
     `unioma bench gw`); the time is the median over the instances;
  2. 1000 calls at N = 64 (20 distinct pairs, cycled: the per-call overhead counts);
  3. the 100 x 100 all-pairs GW matrix at N = 50 (4950 solves; POT in a Python loop, unioma
     in one `gw_pairwise` call with 1 thread, then with every core);
  4. low-rank GW between point clouds at N = 10^3 and 10^4 (`--lowrank-sizes`), rank 10, one
     run each, the factors checked equal to POT's.

BLAS is pinned to one thread before NumPy loads, so POT and unioma's single calls each use one
core. POT and unioma run in turn `--repeats` times on each workload and the fastest run of
each is kept (the machine is shared). Every unioma value is also checked against POT's
(<= POT + 1e-9).

    python bench/python_vs_pot.py [--sizes 32,64,128,256,512] [--repeats 3] [--json OUT]
"""

import os

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import warnings  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import ot  # noqa: E402

from unioma import gromov  # noqa: E402


def cloud(rng, n, d=2):
    x = rng.normal(size=(n, d))
    c = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    return c / c.max()


def timed(f, repeats):
    """Fastest of `repeats` runs (the least disturbed by other load) and the last result."""
    out, ts = None, []
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def alternating(fa, fb, repeats):
    """`fa` and `fb` run in turn `repeats` times each, so that both see the same load; the
    fastest run of each."""
    ta, tb, ra, rb = [], [], None, None
    for _ in range(repeats):
        t, ra = timed(fa, 1)
        ta.append(t)
        t, rb = timed(fb, 1)
        tb.append(t)
    return min(ta), ra, min(tb), rb


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="32,64,128,256,512")
    ap.add_argument("--repeats", type=int, default=3, help="runs of each timing (fastest kept)")
    ap.add_argument("--instances", type=int, default=5)
    ap.add_argument("--calls", type=int, default=1000)
    ap.add_argument("--shapes", type=int, default=100)
    ap.add_argument("--lowrank-sizes", default="1000,10000",
                    help="points per cloud for low-rank GW (rank 10, one run each: POT takes "
                    "seconds at 10^4)")
    ap.add_argument("--entropic-instances", type=int, default=1,
                    help="instances per entropic row (the median is reported; each is printed)")
    ap.add_argument("--entropic-sizes", default="64,128,256",
                    help="sizes of the entropic GW rows (epsilon 0.1 and 0.01; empty: none)")
    ap.add_argument("--barycenter-sizes", default="128",
                    help="sizes of the barycenter rows (M = 3 and 6) and fused barycenter rows (M = 3)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows, worst = [], -np.inf

    print(f"POT {ot.__version__}, numpy {np.__version__}, cores {os.cpu_count()}")
    print(f"{'workload':<34} {'POT s':>10} {'unioma s':>10} {'ratio':>7}")

    def report(name, tp, tu):
        rows.append({"workload": name, "pot_s": tp, "unioma_s": tu, "ratio": tp / tu})
        print(f"{name:<34} {tp:>10.4f} {tu:>10.4f} {tp / tu:>6.1f}x", flush=True)

    # One untimed warm-up call each.
    w = cloud(rng, 16)
    ot.gromov.gromov_wasserstein2(w, w)
    gromov.gromov_wasserstein2(w, w)
    for n in [int(s) for s in args.sizes.split(",") if s]:
        tps, tus = [], []
        for _ in range(args.instances):
            a, b = cloud(rng, n), cloud(rng, n, d=3)
            tp, vp, tu, vu = alternating(
                lambda: float(ot.gromov.gromov_wasserstein2(a, b)),
                lambda: float(gromov.gromov_wasserstein2(a, b)),
                args.repeats,
            )
            tps.append(tp)
            tus.append(tu)
            worst = max(worst, vu - vp)
        report(f"one call, N = {n}", statistics.median(tps), statistics.median(tus))

    # Fused (alpha 0.5, a feature cost between the clouds) and semi-relaxed GW, same inputs.
    for n in [int(s) for s in args.sizes.split(",") if s]:
        for name, pot_f, our_f in [
            (
                "fused GW",
                lambda a, b, m: float(ot.gromov.fused_gromov_wasserstein2(m, a, b, alpha=0.5)),
                lambda a, b, m: float(gromov.fused_gromov_wasserstein2(m, a, b, alpha=0.5)),
            ),
            (
                "semi-relaxed GW",
                lambda a, b, m: float(ot.gromov.semirelaxed_gromov_wasserstein2(a, b)),
                lambda a, b, m: float(gromov.semirelaxed_gromov_wasserstein2(a, b)),
            ),
        ]:
            tps, tus = [], []
            for _ in range(args.instances):
                xa, xb = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
                a, b = cloud(rng, n), cloud(rng, n, d=3)
                m = np.sqrt(((xa[:, None, :] - xb[None, :, :]) ** 2).sum(-1))
                m /= m.max()
                tp, vp, tu, vu = alternating(
                    lambda: pot_f(a, b, m), lambda: our_f(a, b, m), args.repeats
                )
                tps.append(tp)
                tus.append(tu)
                worst = max(worst, vu - vp)
            report(f"{name}, N = {n}", statistics.median(tps), statistics.median(tus))

    # Entropic GW (PGD, POT's defaults) at epsilon 0.1 and 0.01: values are reported by the
    # solvers' own stopping rules, not held to the exact solvers' bar.
    for eps in (0.1, 0.01):
        for n in [int(v) for v in args.entropic_sizes.split(",") if v]:
            tps, tus = [], []
            for _ in range(args.entropic_instances):
                a, b = cloud(rng, n), cloud(rng, n, d=3)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # POT's Sinkhorn warns when it hits its cap
                    tp, _, tu, _ = alternating(
                        lambda: float(ot.gromov.entropic_gromov_wasserstein2(a, b, epsilon=eps)),
                        lambda: float(gromov.entropic_gromov_wasserstein2(a, b, epsilon=eps)),
                        args.repeats,
                    )
                tps.append(tp)
                tus.append(tu)
                if args.entropic_instances > 1:
                    print(f"  instance: POT {tp:.4f} s, unioma {tu:.4f} s, {tp / tu:.1f}x", flush=True)
            report(f"entropic GW eps {eps}, N = {n}", statistics.median(tps), statistics.median(tus))

    # Barycenters: 10 outer iterations from POT's random start; fused: points as features.
    for n in [int(v) for v in args.barycenter_sizes.split(",") if v]:
        for m in (3, 6):
            cs = [cloud(rng, n, d=2 + i % 3) for i in range(m)]
            kw = dict(lambdas=[1 / m] * m, max_iter=10, random_state=0)
            tp, _, tu, _ = alternating(
                lambda: ot.gromov.gromov_barycenters(n, cs, **kw),
                lambda: gromov.gromov_barycenters(n, cs, threads=1, **kw),
                args.repeats,
            )
            report(f"barycenter M = {m}, N = {n}", tp, tu)
        ys = [rng.uniform(size=(n, 3)) for _ in range(3)]
        cs = [np.sqrt(((y[:, None] - y[None]) ** 2).sum(-1)) for y in ys]
        kw = dict(lambdas=[1 / 3] * 3, max_iter=10, random_state=0)
        tp, (xp, cp), tu, (xu, cu) = alternating(
            lambda: ot.gromov.fgw_barycenters(n, ys, cs, **kw),
            lambda: gromov.fgw_barycenters(n, ys, cs, **kw),
            args.repeats,
        )
        assert np.allclose(cu, cp, rtol=0, atol=1e-9), "fused barycenter differs from POT's"
        report(f"fused barycenter M = 3, N = {n}", tp, tu)

    if args.calls:  # 0 leaves the per-call row out
        pairs = [(cloud(rng, 64), cloud(rng, 64)) for _ in range(20)]
        k = args.calls

        def loop(f):
            return [float(f(*pairs[i % 20])) for i in range(k)]

        tp, vp, tu, vu = alternating(
            lambda: loop(ot.gromov.gromov_wasserstein2), lambda: loop(gromov.gromov_wasserstein2), args.repeats
        )
        worst = max(worst, max(u - p for u, p in zip(vu, vp)))
        report(f"{k} calls, N = 64", tp, tu)

    if args.shapes:  # 0 leaves the all-pairs rows out
        s = args.shapes
        shapes = [cloud(rng, 50) for _ in range(s)]

        def pot_pairwise():
            d = np.zeros((s, s))
            for i in range(s):
                for j in range(i + 1, s):
                    d[i, j] = d[j, i] = float(ot.gromov.gromov_wasserstein2(shapes[i], shapes[j]))
            return d

        tp, dp, tu1, du = alternating(
            pot_pairwise, lambda: gromov.gw_pairwise(shapes, threads=1), args.repeats
        )
        tua, du2 = timed(lambda: gromov.gw_pairwise(shapes), args.repeats)
        assert np.array_equal(du, du2)
        worst = max(worst, float((du - dp).max()))
        report(f"{s}x{s} all-pairs, N = 50, 1 thread", tp, tu1)
        report(f"{s}x{s} all-pairs, N = 50, {os.cpu_count()} threads", tp, tua)

    # Low-rank GW: two Gaussian-blob clouds (2-d against 3-d), rank 10, POT's defaults and
    # start (unioma draws POT's), so both run the same iterations; one run each.
    for n in [int(v) for v in args.lowrank_sizes.split(",") if v]:
        def blobs(d):
            k = n // 3
            c = np.zeros(d)
            c[0] = 2.0
            return np.vstack([rng.normal(size=(k, d)) * 0.3 + c,
                              rng.normal(size=(n - k, d)) * 0.6 - c])
        xs, xt = blobs(2), blobs(3)
        tp, (qp, *_), tu, (qu, *_) = alternating(
            lambda: ot.gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=10),
            lambda: gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=10),
            1,
        )
        # The same iterates: the factors agree to rounding (values are not compared: POT's
        # log figure has another constant term, see the function's docstring).
        assert np.allclose(qu, qp, rtol=1e-6, atol=1e-12), "low-rank factors differ from POT's"
        report(f"low-rank GW, rank 10, N = {n}", tp, tu)

    ok = worst <= 1e-9
    print(f"largest unioma - POT value difference: {worst:.3e} ({'ok' if ok else 'ABOVE 1e-9'})")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"rows": rows, "worst_value_diff": worst}, f, indent=1)


if __name__ == "__main__":
    main()
