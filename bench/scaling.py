"""Time against N through Python, unioma beside POT where POT finishes: exact GW (N = 64 ... 4096),
entropic GW (epsilon 0.1, N = 64 ... 1024), the barycenter (M = 3, N = 32 ... 512) and low-rank GW
(rank 10, exactly 50 iterations, N = 10^3 ... 10^5). One core each (BLAS and rayon pinned), the
same inputs on both sides, one untimed warm-up call per size, the best of `--repeats` calls; the
fitted exponent is the slope of log time against log N over the three largest sizes.

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 RAYON_NUM_THREADS=1 \\
        crates/unioma-py/.venv/bin/python bench/scaling.py [--quick] [--only NAME] [--json OUT] [--plot OUT.svg]

`--plot` needs matplotlib (not in the test venv: `pip install matplotlib`); `--from-json IN
--plot OUT` draws the figure of an earlier `--json` run.
"""

import argparse
import json
import math
import time

import numpy as np
import ot

from unioma import gromov

FULL = {
    "exact GW": ([64, 128, 256, 512, 1024, 2048, 4096], 1024),
    "entropic GW (eps 0.1)": ([64, 128, 256, 512, 1024], 512),
    "barycenter (M = 3)": ([32, 64, 128, 256, 512], 256),
    "low-rank GW (rank 10, 50 it.)": ([1000, 3000, 10000, 30000, 100000], 10000),
}
QUICK = {
    "exact GW": ([64, 128, 256], 256),
    "entropic GW (eps 0.1)": ([64, 128], 128),
    "barycenter (M = 3)": ([32, 64], 64),
    "low-rank GW (rank 10, 50 it.)": ([1000, 3000], 3000),
}


def structure(rng, n, d):
    x = rng.uniform(size=(n, d))
    c = ot.dist(x, x, metric="euclidean")
    return c / c.max()


def cases(name, n, rng):
    """(unioma call, POT call) on the same inputs."""
    if name.startswith("exact"):
        c1, c2 = structure(rng, n, 2), structure(rng, n, 3)
        return (lambda: gromov.gromov_wasserstein2(c1, c2),
                lambda: ot.gromov.gromov_wasserstein2(c1, c2))
    if name.startswith("entropic"):
        c1, c2 = structure(rng, n, 2), structure(rng, n, 3)
        return (lambda: gromov.entropic_gromov_wasserstein2(c1, c2, epsilon=0.1),
                lambda: ot.gromov.entropic_gromov_wasserstein2(c1, c2, epsilon=0.1))
    if name.startswith("barycenter"):
        cs = [structure(rng, n, d) for d in (2, 3, 4)]
        ps = [ot.unif(n)] * 3
        lam = [1 / 3] * 3
        return (lambda: gromov.gromov_barycenters(n, cs, ps, ot.unif(n), lam, max_iter=10, random_state=0),
                lambda: ot.gromov.gromov_barycenters(n, cs, ps, ot.unif(n), lam, max_iter=10, random_state=0))
    xs, xt = rng.normal(size=(n, 2)), rng.normal(size=(n, 3))
    kw = dict(rank=10, stopThr=0.0, numItermax=50, warn=False)
    return (lambda: gromov.lowrank_gromov_wasserstein_samples(xs, xt, **kw),
            lambda: ot.gromov.lowrank_gromov_wasserstein_samples(xs, xt, **kw))


def best(f, repeats, budget):
    f()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
        if sum(times) > budget:
            break
    return min(times)


def slope(ns, ts):
    pts = [(math.log(n), math.log(t)) for n, t in zip(ns, ts) if t is not None][-3:]
    if len(pts) < 2:
        return None
    mx = sum(p[0] for p in pts) / len(pts)
    my = sum(p[1] for p in pts) / len(pts)
    return sum((x - mx) * (y - my) for x, y in pts) / sum((x - mx) ** 2 for x, _ in pts)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", help="run the families whose name contains this")
    ap.add_argument("--json")
    ap.add_argument("--from-json", help="plot the figures of an earlier --json run instead of measuring")
    ap.add_argument("--plot")
    a = ap.parse_args()
    table = QUICK if a.quick else FULL
    if a.only:
        table = {k: v for k, v in table.items() if a.only in k}
    out = {}
    if a.from_json:
        with open(a.from_json) as f:
            out = json.load(f)
        table = {}
    for name, (sizes, pot_max) in table.items():
        rows = []
        for n in sizes:
            rng = np.random.default_rng(n)
            ours, pot = cases(name, n, rng)
            t_ours = best(ours, a.repeats, 60.0)
            t_pot = best(pot, a.repeats, 60.0) if n <= pot_max else None
            rows.append({"n": n, "unioma_s": t_ours, "pot_s": t_pot})
            ratio = f"{t_pot / t_ours:7.1f}x" if t_pot else "      -"
            pot_s = f"{t_pot:10.4f}" if t_pot else "         -"
            print(f"{name:30s} N = {n:>6}: unioma {t_ours:10.4f} s   POT {pot_s} s  {ratio}", flush=True)
        e_ours = slope([r["n"] for r in rows], [r["unioma_s"] for r in rows])
        e_pot = slope([r["n"] for r in rows], [r["pot_s"] for r in rows])
        out[name] = {"rows": rows, "exponent_unioma": e_ours, "exponent_pot": e_pot}
        print(f"{name:30s} fitted exponent: unioma {e_ours:.2f}" + (f", POT {e_pot:.2f}" if e_pot else ""), flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    if a.plot:
        import matplotlib
        import matplotlib.ticker

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, len(out), figsize=(4 * len(out), 3.6))
        for ax, (name, r) in zip(axes, out.items()):
            ns = [x["n"] for x in r["rows"]]
            ax.loglog(ns, [x["unioma_s"] for x in r["rows"]], "o-", label=f"unioma (slope {r['exponent_unioma']:.2f})")
            pot = [(x["n"], x["pot_s"]) for x in r["rows"] if x["pot_s"]]
            if pot:
                lab = f"POT (slope {r['exponent_pot']:.2f})" if r["exponent_pot"] else "POT"
                ax.loglog(*zip(*pot), "s--", label=lab)
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
            ax.set_title(name, fontsize=9)
            ax.set_xlabel("N")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=7)
        axes[0].set_ylabel("seconds (one core)")
        fig.tight_layout()
        fig.savefig(a.plot, dpi=110)


if __name__ == "__main__":
    main()
