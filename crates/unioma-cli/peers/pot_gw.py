"""Times POT on the inputs `unioma bench` wrote, on one thread; prints one JSON object.

Called by `unioma bench gw|barycenter --pot PYTHON` with the path of a job file:
  {"kind": "gw", "cases": [{"c1": "...npy", "c2": "...npy"}, ...]}
  {"kind": "barycenter", "inputs": [...], "weights": [...], "size": N, "max_iter": K, "init": "...npy"}
The caller sets OMP/OPENBLAS/MKL_NUM_THREADS=1 before this interpreter starts.
"""
import json
import sys
import time

import numpy as np
import ot


def gw_cases(job):
    out = []
    # Untimed warm-up call, as on our side.
    first = np.load(job["cases"][0]["c1"])
    ot.gromov.gromov_wasserstein(first, first, ot.unif(first.shape[0]), ot.unif(first.shape[0]))
    for case in job["cases"]:
        c1, c2 = np.load(case["c1"]), np.load(case["c2"])
        p, q = ot.unif(c1.shape[0]), ot.unif(c2.shape[0])
        t0 = time.perf_counter()
        _, log = ot.gromov.gromov_wasserstein(c1, c2, p, q, loss_fun="square_loss", log=True)
        seconds = time.perf_counter() - t0
        out.append({"seconds": seconds, "gw": float(log["gw_dist"])})
    return out


def barycenter(job):
    cs = [np.load(p) for p in job["inputs"]]
    ps = [ot.unif(c.shape[0]) for c in cs]
    n = job["size"]
    init = np.load(job["init"])
    t0 = time.perf_counter()
    c = ot.gromov.gromov_barycenters(n, cs, ps, ot.unif(n), job["weights"], loss_fun="square_loss",
                                      max_iter=job["max_iter"], init_C=init)
    seconds = time.perf_counter() - t0
    obj = sum(w * ot.gromov.gromov_wasserstein2(c, cs_, ot.unif(n), p_) for w, cs_, p_ in zip(job["weights"], cs, ps))
    return {"seconds": seconds, "objective": float(obj)}


def main():
    with open(sys.argv[1]) as f:
        job = json.load(f)
    result = gw_cases(job) if job["kind"] == "gw" else barycenter(job)
    json.dump({"pot_version": ot.__version__, "numpy_version": np.__version__, "result": result}, sys.stdout)


if __name__ == "__main__":
    main()
