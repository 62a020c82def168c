"""Fused GW (alpha 0.5) and semi-relaxed GW: POT against unioma-ot on the same inputs,
single-threaded, best of REPEATS one-shot solves. A benchmark, not a test.

From the repository root, with a Python that has POT (crates/unioma-py/.venv has 0.9.7.post1):

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 RAYON_NUM_THREADS=1 \
        crates/unioma-py/.venv/bin/python crates/unioma-ot/bench/fused_vs_pot.py [SIZES]

SIZES defaults to 64,128,256,512; "it" is our Frank–Wolfe iteration count, "value gap" ours
minus POT's. Inputs: two clouds of uniform points in 2-d and 3-d
(Euclidean distances, max 1) and M the squared distances between random 3-d features (max 1).
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np
import ot

sizes = [int(s) for s in (sys.argv[1] if len(sys.argv) > 1 else "64,128,256,512").split(",")]
repeats = int(os.environ.get("REPEATS", "5"))
rng = np.random.default_rng(7)


def dist(x):
    c = np.sqrt(((x[:, None, :] - x[None, :, :]) ** 2).sum(-1))
    return c / c.max()


def best(f):
    t_best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = f()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best * 1e3, out


root = tempfile.mkdtemp(prefix="fused_vs_pot_")
pot = {}
for n in sizes:
    c1, c2 = dist(rng.uniform(size=(n, 2))), dist(rng.uniform(size=(n, 3)))
    f1, f2 = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    m = ((f1[:, None, :] - f2[None, :, :]) ** 2).sum(-1)
    m /= m.max()
    name = f"n{n:05d}"
    os.makedirs(os.path.join(root, name))
    for k, v in {"C1": c1, "C2": c2, "M": m}.items():
        np.save(os.path.join(root, name, k + ".npy"), v)
    fgw_ms, fgw = best(lambda: ot.gromov.fused_gromov_wasserstein2(m, c1, c2, alpha=0.5))
    srgw_ms, srgw = best(lambda: ot.gromov.semirelaxed_gromov_wasserstein2(c1, c2))
    pot[name] = (fgw_ms, float(fgw), srgw_ms, float(srgw))

here = os.path.dirname(os.path.abspath(__file__))
out = subprocess.run(
    ["cargo", "run", "-q", "--release", "-p", "unioma-ot", "--example", "fused_timing", "--", root],
    cwd=os.path.join(here, "..", "..", ".."),
    check=True,
    capture_output=True,
    text=True,
).stdout
shutil.rmtree(root)
print(f"POT {ot.__version__}, numpy {np.__version__}, best of {repeats}, alpha 0.5 for FGW")
print(f"{'N':>5} | {'FGW POT ms':>10} {'ours ms':>9} {'x':>6} {'it':>3} {'value gap':>10} | "
      f"{'srGW POT ms':>11} {'ours ms':>9} {'x':>6} {'it':>3} {'value gap':>10}")
for line in out.splitlines():
    r = json.loads(line)
    pf, pv, ps, psv = pot[r["case"]]
    print(f"{int(r['case'][1:]):>5} | {pf:>10.2f} {r['fgw_ms']:>9.2f} {pf / r['fgw_ms']:>6.1f} "
          f"{r['fgw_iterations']:>3} {r['fgw'] - pv:>+10.1e} | {ps:>11.2f} {r['srgw_ms']:>9.2f} "
          f"{ps / r['srgw_ms']:>6.1f} {r['srgw_iterations']:>3} {r['srgw'] - psv:>+10.1e}")
