"""Low-rank GW: POT against unioma-ot on the same inputs and the same start, single-threaded.
A benchmark, not a test.

From the repository root, with a Python that has POT (crates/unioma-py/.venv has 0.9.7.post1):

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 RAYON_NUM_THREADS=1 \
        crates/unioma-py/.venv/bin/python crates/unioma-ot/bench/lowrank_vs_pot.py [SIZES]

SIZES defaults to 1000,10000,100000; RANK (default 10) is the rank, POT runs up to POT_MAX
points (default 10000); with ITERS set, both sides run exactly that many iterations (stopping
threshold 0) instead of stopping by POT's rule. Inputs: n points in two Gaussian blobs in 2-d against n in 3-d, uniform
weights, POT's default options and its random start (seed_init 49), which unioma-ot is given
too, so both run the same iterations. Each solve runs in a fresh process, which reports its
peak resident memory (POT: ru_maxrss of the Python process; ours: VmHWM), inputs included.
"""

import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np


def blobs(rng, n, d):
    k = n // 3
    c = np.zeros(d)
    c[0] = 2.0
    return np.vstack(
        [rng.normal(size=(k, d)) * 0.3 + c, rng.normal(size=(n - k, d)) * 0.6 - c]
    )


def run_pot(case, rank):
    """One POT solve on a case folder; prints a JSON line."""
    import ot
    import ot.gromov._lowrank as lr

    calls = [0]
    dykstra = lr._LR_Dysktra

    def counted(*args, **kwargs):
        calls[0] += 1
        return dykstra(*args, **kwargs)

    lr._LR_Dysktra = counted  # one projection per mirror-descent iteration
    xs, xt = np.load(os.path.join(case, "xs.npy")), np.load(os.path.join(case, "xt.npy"))
    t = time.perf_counter()
    iters = os.environ.get("ITERS")
    fixed = {"stopThr": 0.0, "numItermax": int(iters)} if iters else {}
    q, r, g = ot.gromov.lowrank_gromov_wasserstein_samples(xs, xt, rank=rank, **fixed)
    seconds = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"seconds": seconds, "value": plan_value(xs, xt, q, r, g),
                      "iterations": calls[0], "peak_rss_mib": peak}))


def plan_value(xs, xt, q, r, g):
    """GW objective of Q diag(1/g) R^T on POT's rescaled costs, with the plan's own marginals,
    from the factors (the figure unioma-ot reports as value)."""
    from ot.lowrank import compute_lr_sqeuclidean_matrix

    a1, a2 = compute_lr_sqeuclidean_matrix(xs, xs, True)
    b1, b2 = compute_lr_sqeuclidean_matrix(xt, xt, True)
    p, w = q @ (r.sum(0) / g), r @ (q.sum(0) / g)

    def squared(f1, f2, v):
        return float(np.sum((f1.T @ (f1 * v[:, None])) * (f2.T @ (f2 * v[:, None]))))

    u = (a1.T @ q).T @ (a2.T @ q)
    v = (r.T @ b1) @ (b2.T @ r)
    cross = float(np.sum(u * v.T / np.outer(g, g)))
    return squared(a1, a2, p) + squared(b1, b2, w) - 2 * cross


if len(sys.argv) > 2 and sys.argv[1] == "--pot":
    run_pot(sys.argv[2], int(sys.argv[3]))
    sys.exit(0)

from ot.lowrank import _init_lr_sinkhorn  # noqa: E402

sizes = [int(s) for s in (sys.argv[1] if len(sys.argv) > 1 else "1000,10000,100000").split(",")]
rank = int(os.environ.get("RANK", "10"))
pot_max = int(os.environ.get("POT_MAX", "10000"))
rng = np.random.default_rng(11)
here = os.path.dirname(os.path.abspath(__file__))
repo = os.path.join(here, "..", "..", "..")
subprocess.run(["cargo", "build", "-q", "--release", "-p", "unioma-ot", "--example",
                "lowrank_timing"], cwd=repo, check=True)
root = tempfile.mkdtemp(prefix="lowrank_vs_pot_")
iters = os.environ.get("ITERS")
print(f"rank {rank}; POT's default options" + (f" but {iters} iterations" if iters else "")
      + ", its start; one solve per side")
print(f"{'N':>7} | {'POT s':>8} {'MiB':>7} {'it':>5} | {'ours s':>8} {'MiB':>7} {'it':>5} "
      f"{'POT/ours':>8} | {'value gap':>10} {'marg L1':>8}")
for n in sizes:
    xs, xt = blobs(rng, n, 2), blobs(rng, n, 3)
    a, b = np.full(n, 1.0 / n), np.full(n, 1.0 / n)
    q0, r0, g0 = _init_lr_sinkhorn(xs, xt, a, b, rank, init="random", reg_init=None,
                                   random_state=49)
    case = os.path.join(root, f"n{n:07d}")
    os.makedirs(case)
    for k, v in {"xs": xs, "xt": xt, "Q0": q0, "R0": r0, "g0": g0}.items():
        np.save(os.path.join(case, k + ".npy"), v)
    pot = None
    if n <= pot_max:
        out = subprocess.run([sys.executable, __file__, "--pot", case, str(rank)],
                             check=True, capture_output=True, text=True).stdout
        pot = json.loads(out.splitlines()[-1])
    exe = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(repo, "target")),
                       "release", "examples", "lowrank_timing")
    ours = json.loads(subprocess.run([exe, case], check=True, capture_output=True,
                                     text=True).stdout)
    if pot:
        print(f"{n:>7} | {pot['seconds']:>8.2f} {pot['peak_rss_mib']:>7.0f} "
              f"{pot['iterations']:>5} | {ours['seconds']:>8.2f} {ours['peak_rss_mib']:>7.0f} "
              f"{ours['iterations']:>5} {pot['seconds'] / ours['seconds']:>8.1f} | "
              f"{ours['value'] - pot['value']:>+10.1e} {ours['marginal_l1']:>8.1e}")
    else:
        print(f"{n:>7} | {'-':>8} {'-':>7} {'-':>5} | {ours['seconds']:>8.2f} "
              f"{ours['peak_rss_mib']:>7.0f} {ours['iterations']:>5} {'-':>8} | "
              f"{'-':>10} {ours['marginal_l1']:>8.1e}")
    shutil.rmtree(case)
shutil.rmtree(root)
