"""unioma.kernels against NumPy re-derivations and kernel properties."""

import json

import numpy as np
import pytest

from unioma import kernels


def sqdist(x):
    return ((x[:, None, :] - x[None, :, :]) ** 2).sum(-1)


def test_rbf_median_heuristic():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(21, 4)) * [1, 2, 3, 4] + 10
    K, gamma = kernels.rbf(x)
    d2 = sqdist(x)
    iu = np.triu_indices(21, 1)
    assert gamma == pytest.approx(1.0 / np.median(d2[iu]), rel=1e-12)
    np.testing.assert_allclose(K, np.exp(-gamma * d2), rtol=0, atol=1e-12)
    assert (np.diag(K) == 1).all()
    # An even number of pairs takes the mean of the two middle values.
    x = rng.normal(size=(5, 2))
    _, g = kernels.rbf(x)
    assert g == pytest.approx(1.0 / np.median(sqdist(x)[np.triu_indices(5, 1)]), rel=1e-12)


def test_rbf_given_gamma_and_standardize():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(15, 3)) * [1, 100, 0.01]
    K, g = kernels.rbf(x, gamma=0.3)
    assert g == 0.3
    np.testing.assert_allclose(K, np.exp(-0.3 * sqdist(x)), rtol=0, atol=1e-12)
    z = (x - x.mean(0)) / x.std(0, ddof=1)
    Ks, gs = kernels.rbf(x, standardize=True)
    want_g = 1.0 / np.median(sqdist(z)[np.triu_indices(15, 1)])
    assert gs == pytest.approx(want_g, rel=1e-12)
    np.testing.assert_allclose(Ks, np.exp(-gs * sqdist(z)), rtol=0, atol=1e-12)
    # float32 and Fortran order give the same kernel.
    K32, _ = kernels.rbf(np.asfortranarray(x.astype(np.float32)), gamma=0.3)
    np.testing.assert_allclose(K32, np.exp(-0.3 * sqdist(x.astype(np.float32).astype(np.float64))), atol=1e-12)
    with pytest.raises(ValueError, match="gamma"):
        kernels.rbf(x, gamma=-1.0)
    with pytest.raises(ValueError, match="2-d"):
        kernels.rbf(np.ones(4))


def numpy_cka(a, b):
    n = len(a)
    h = np.eye(n) - 1.0 / n
    a, b = h @ a @ h, h @ b @ h
    return (a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum())


def test_cka():
    rng = np.random.default_rng(2)
    x, y = rng.normal(size=(30, 5)), rng.normal(size=(30, 3))
    k1, k2 = x @ x.T, y @ y.T
    assert kernels.cka(k1, k2) == pytest.approx(numpy_cka(k1, k2), rel=1e-12)
    assert kernels.cka(k1, k1) == pytest.approx(1.0, abs=1e-12)
    assert kernels.cka(k1, 7.0 * k1) == pytest.approx(1.0, abs=1e-12)
    assert 0.0 <= kernels.cka(k1, k2) <= 1.0
    with pytest.raises(ValueError, match="K2"):
        kernels.cka(k1, np.eye(4))


def numpy_knn(a, b, k):
    n = len(a)
    shared = 0
    for i in range(n):
        def nb(m):
            others = [j for j in range(n) if j != i]
            return set(sorted(others, key=lambda j: (-m[i, j], j))[:k])
        shared += len(nb(a) & nb(b))
    return shared / (n * k)


def test_knn_overlap():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(25, 3))
    k1 = -sqdist(x)
    k2 = -sqdist(x + 0.3 * rng.normal(size=x.shape))
    for k in (1, 5, 10):
        assert kernels.knn_overlap(k1, k2, k=k) == pytest.approx(numpy_knn(k1, k2, k), abs=1e-15)
    assert kernels.knn_overlap(k1, k1) == 1.0
    with pytest.raises(ValueError, match="k"):
        kernels.knn_overlap(k1, k2, k=25)


def two_class_series(rng, n=40, t=20, v=2, missing=0.0):
    time_ = np.linspace(0, 1, t)
    y = np.arange(n) % 2
    x = np.empty((n, t, v))
    for i in range(n):
        base = np.sin(2 * np.pi * time_) if y[i] == 0 else np.cos(2 * np.pi * 3 * time_)
        x[i] = base[:, None] + 0.2 * rng.normal(size=(t, v))
    if missing:
        x[rng.random(x.shape) < missing] = np.nan
    return x, y


@pytest.mark.parametrize("missing", [0.0, 0.3])
def test_tck_kernel_properties(missing):
    rng = np.random.default_rng(4)
    x, y = two_class_series(rng, missing=missing)
    tck = kernels.Tck(randomisations=4, components=5, seed=1).fit(x)
    assert tck.ensemble_size == 4 * 4
    K = tck.kernel()
    assert np.isfinite(K).all()
    np.testing.assert_allclose(np.diag(K), 1.0, atol=1e-12)
    np.testing.assert_allclose(K, K.T, atol=1e-12)
    assert np.linalg.eigvalsh(K).min() > -1e-9
    same = K[y[:, None] == y[None, :]].mean()
    other = K[y[:, None] != y[None, :]].mean()
    assert same > other + 0.2, (same, other)
    # Features of the training series, recomputed, match those of the fit.
    np.testing.assert_allclose(tck.features(x), tck.features(), atol=1e-12)
    # Seeded: the same fit twice gives the same kernel.
    K2 = kernels.Tck(randomisations=4, components=5, seed=1).fit(x).kernel()
    np.testing.assert_array_equal(K, K2)


def test_tck_new_series_json_and_errors():
    rng = np.random.default_rng(5)
    x, y = two_class_series(rng)
    xt, yt = two_class_series(rng, n=10)
    tck = kernels.Tck(randomisations=3, components=4, seed=0).fit(x)
    Kx = tck.kernel(xt, x)
    assert Kx.shape == (10, 40)
    # Each test series is most similar, on average, to its own class.
    for i in range(10):
        assert Kx[i, y == yt[i]].mean() > Kx[i, y != yt[i]].mean()
    back = kernels.Tck.from_json(tck.to_json())
    np.testing.assert_allclose(back.features(xt), tck.features(xt), atol=1e-12)
    assert json.loads(tck.to_json())["format"] == "unioma-tck/1"
    np.testing.assert_allclose(tck.kernel(xt, normalize=False), tck.kernel(xt) * tck.ensemble_size)
    with pytest.raises(ValueError, match="every value missing"):
        bad = x.copy()
        bad[3] = np.nan
        kernels.Tck(randomisations=2, components=3).fit(bad)
    with pytest.raises(ValueError, match="fitted on series"):
        tck.features(np.zeros((2, 7, 2)))
    with pytest.raises(ValueError, match="not fitted"):
        kernels.Tck().kernel()
    with pytest.raises(ValueError, match="3-d"):
        kernels.Tck().fit(np.zeros((4, 5)))


def test_consensus_of_identical_kernels_is_that_kernel():
    rng = np.random.default_rng(6)
    K, _ = kernels.rbf(rng.normal(size=(12, 3)))
    C = kernels.consensus([K, K], [0.5, 0.5])
    np.testing.assert_allclose(C, K, atol=1e-9)
    with pytest.raises(ValueError, match="sums to"):
        kernels.consensus([K, K], [0.5, 0.6])


def test_tck_options_and_kernel_sizes_are_checked_by_name():
    for kw, match in (
        (dict(min_n=float("nan")), "min_n must be a fraction"),
        (dict(min_n=2.0), "min_n must be a fraction"),
        (dict(randomisations=-1), "randomisations must be an integer"),
        (dict(iterations=0), "iterations must be an integer"),
        (dict(seed=-1), "seed must be an integer"),
        (dict(seed=2**70), "seed must be below"),
        (dict(components=-3), "components must be an integer"),
    ):
        with pytest.raises(ValueError, match=match):
            kernels.Tck(**kw)
    with pytest.raises(ValueError, match="between 1 and 7 for 8 samples"):
        kernels.knn_overlap(np.eye(8), np.eye(8), k=8)
    with pytest.raises(ValueError, match="memory budget"):
        kernels.rbf(np.broadcast_to(np.float64(1.0), (60000, 2)))
    with pytest.raises(ValueError, match="memory budget"):
        kernels.consensus([np.eye(3), np.eye(3)], [0.5, 0.5], size=10**6)
