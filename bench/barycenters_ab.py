"""The barycenters under two builds of unioma and POT, in turn on the same inputs, so that a
machine whose speed drifts between runs meets all three alike: `fgw_barycenters` (M = 3 point
clouds with their coordinates as features) and `gromov_barycenters` (M = 3 clouds), POT's
defaults, 10 rounds from POT's random start, one thread. Prints the best time of each, the
ratios against POT and the largest difference of the results.

Make BASE from an earlier checkout's wheel (the package imports itself relatively, so it runs
under another name):

    pip install --no-deps --target /tmp/base path/to/unioma-*.whl
    mv /tmp/base/unioma /tmp/base/unioma_base
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 RAYON_NUM_THREADS=1 \\
        python bench/barycenters_ab.py /tmp/base [--sizes 64,128,256] [--repeats 6]
"""

import argparse
import sys
import time

import numpy as np
import ot


def best(f, repeats):
    ts, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("base", help="a folder holding the other build as the package unioma_base")
    ap.add_argument("--sizes", default="64,128,256")
    ap.add_argument("--repeats", type=int, default=6)
    a = ap.parse_args()
    sys.path.insert(0, a.base)
    from unioma import gromov as new
    from unioma_base import gromov as base

    rng = np.random.default_rng(0)
    kw = dict(lambdas=[1 / 3] * 3, max_iter=10, random_state=0)
    for n in [int(v) for v in a.sizes.split(",") if v]:
        ys = [rng.uniform(size=(n, 3)) for _ in range(3)]
        cs = [np.sqrt(((y[:, None] - y[None]) ** 2).sum(-1)) for y in ys]
        rows = {
            "fgw_barycenters": (
                lambda g: g.fgw_barycenters(n, ys, cs, **kw),
                lambda: ot.gromov.fgw_barycenters(n, ys, cs, **kw),
                lambda r: r[1],
            ),
            "gromov_barycenters": (
                lambda g: g.gromov_barycenters(n, cs, threads=1, **kw),
                lambda: ot.gromov.gromov_barycenters(n, cs, **kw),
                lambda r: r,
            ),
        }
        for name, (ours, pot, structure) in rows.items():
            tb, tn = [], []
            for _ in range(a.repeats):  # the two builds in turn
                tb.append(best(lambda: ours(base), 1)[0])
                tn.append(best(lambda: ours(new), 1)[0])
            tp, rp = best(pot, 2)
            cb, cn = structure(ours(base)), structure(ours(new))
            print(
                f"{name} N = {n}: POT {1e3 * tp:.1f} ms, base {1e3 * min(tb):.2f} ms "
                f"({tp / min(tb):.1f}x), new {1e3 * min(tn):.2f} ms ({tp / min(tn):.1f}x); "
                f"|C new - base| {np.abs(cn - cb).max():.1e}, |C new - POT| {np.abs(cn - structure(rp)).max():.1e}",
                flush=True,
            )


if __name__ == "__main__":
    main()
