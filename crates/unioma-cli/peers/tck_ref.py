"""Times the reference TCK (PyPI package `tck`) on X.npy and saves its training kernel.

Called by `unioma bench tck --reference PYTHON` as: tck_ref.py X.npy K_out.npy
Prints one JSON object: fit and kernel seconds. The package parallelises over mixtures with a
process pool over all cores, as `unioma` does with threads.
"""
import contextlib
import io
import json
import sys
import time

import numpy as np
from tck.TCK import TCK


def main():
    x = np.load(sys.argv[1])
    with contextlib.redirect_stdout(io.StringIO()):
        t0 = time.perf_counter()
        model = TCK(G=30).fit(x)
        t1 = time.perf_counter()
        k = model.predict(mode="tr-tr")
        t2 = time.perf_counter()
    np.save(sys.argv[2], k)
    json.dump({"fit_seconds": t1 - t0, "kernel_seconds": t2 - t1}, sys.stdout)


if __name__ == "__main__":
    main()
