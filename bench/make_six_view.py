"""A six-view vector data set for timing the training step on MLP encoders (issue 15).

The views have the sizes of the UCI multiple-features digits set (76, 216, 64, 240, 47, 6), the
usual six-view vector benchmark, which is not in the checkout: each sample has a class (10) and a
latent vector; each view is a fixed random non-linear map of the latent plus noise. Only the
shapes matter for timing. Writes `<out>/<view>.npy` and `<out>/digit.npy`.

    python3 bench/make_six_view.py OUT [SAMPLES] [SEED]
"""
import os
import sys

import numpy as np

VIEWS = {"fou": 76, "fac": 216, "kar": 64, "pix": 240, "zer": 47, "mor": 6}

out = sys.argv[1]
n = int(sys.argv[2]) if len(sys.argv) > 2 else 2000
rng = np.random.default_rng(int(sys.argv[3]) if len(sys.argv) > 3 else 0)
os.makedirs(out, exist_ok=True)
digit = rng.integers(0, 10, n)
centres = rng.normal(size=(10, 8))
latent = centres[digit] + 0.5 * rng.normal(size=(n, 8))
for name, dim in VIEWS.items():
    a = rng.normal(size=(8, dim)) / np.sqrt(8)
    x = np.tanh(latent @ a) + 0.3 * rng.normal(size=(n, dim))
    np.save(os.path.join(out, f"{name}.npy"), x.astype(np.float32))
np.save(os.path.join(out, "digit.npy"), digit.astype(np.int64))
