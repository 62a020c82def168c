"""Input-space kernels and structure metrics of `unioma_kernels`: the RBF with the median
heuristic, the Time Series Cluster Kernel (missing values as NaN), linear CKA and k-NN overlap.
"""

from __future__ import annotations

from typing import Any, Optional, Tuple

import numpy as np

from . import _unioma
from ._arrays import as_float, count, real

__all__ = ["rbf", "Tck", "cka", "knn_overlap", "consensus"]


def rbf(
    X: Any, gamma: Optional[float] = None, standardize: bool = False
) -> Tuple[np.ndarray, float]:
    """`K_ij = exp(-gamma |x_i - x_j|²)` of the rows of `X` (N x D). With `gamma=None` the
    median heuristic `gamma = 1 / median_{i<j} |x_i - x_j|²` is used; `standardize=True`
    scales each dimension to zero mean and unit variance first (as the trainer's input kernels
    do). Returns `(K, gamma)`."""
    x = as_float(X, "X", ndim=2)
    return _unioma.rbf(x, None if gamma is None else real(gamma, "gamma"), bool(standardize))


def cka(K1: Any, K2: Any) -> float:
    """Linear CKA `<H K1 H, H K2 H> / (|H K1 H| |H K2 H|)` of two N x N kernels."""
    return _unioma.cka(as_float(K1, "K1"), as_float(K2, "K2"))


def knn_overlap(K1: Any, K2: Any, k: int = 10) -> float:
    """Mean fraction of shared `k` nearest neighbours (largest similarity, self excluded)."""
    return _unioma.knn_overlap(as_float(K1, "K1"), as_float(K2, "K2"), count(k, "k"))


class Tck:
    """Time Series Cluster Kernel (Mikalsen et al. 2018) for series `X` of shape (N, T, V);
    NaN marks a missing value. Defaults are the reference implementation's.

    >>> tck = Tck(seed=0).fit(X_train)
    >>> K = tck.kernel()                 # training kernel, unit diagonal
    >>> K_test = tck.kernel(X_test, X_train)
    """

    def __init__(
        self,
        components: Optional[int] = None,
        randomisations: int = 30,
        min_n: float = 0.8,
        min_v: Optional[int] = None,
        max_v: Optional[int] = None,
        min_t: int = 6,
        max_t: Optional[int] = None,
        iterations: int = 20,
        seed: int = 0,
    ) -> None:
        def opt_count(x: Any, name: str) -> Optional[int]:
            return None if x is None else count(x, name)

        n = real(min_n, "min_n")
        if not (0.0 < n <= 1.0):
            raise ValueError(f"min_n must be a fraction in (0, 1], got {min_n}")
        s = count(seed, "seed", minimum=0)
        if s >= 1 << 64:
            raise ValueError(f"seed must be below 2^64, got {seed}")
        self.params = dict(
            components=opt_count(components, "components"),
            randomisations=count(randomisations, "randomisations"),
            min_n=n,
            min_v=opt_count(min_v, "min_v"),
            max_v=opt_count(max_v, "max_v"),
            min_t=count(min_t, "min_t"),
            max_t=opt_count(max_t, "max_t"),
            iterations=count(iterations, "iterations"),
            seed=s,
        )
        self._model: Any = None
        self._train: Optional[np.ndarray] = None

    def fit(self, X: Any) -> "Tck":
        """Fits the ensemble of Gaussian mixtures on `X` (N, T, V). Returns `self`."""
        x = as_float(X, "X", ndim=3)
        self._model, self._train = _unioma.TckModel.fit(x, **self.params)
        return self

    def _fitted(self) -> Any:
        if self._model is None:
            raise ValueError("this Tck is not fitted yet; call fit(X) first")
        return self._model

    @property
    def ensemble_size(self) -> int:
        """Number of mixtures G (C - 1): the diagonal of the unnormalised kernel."""
        return self._fitted().ensemble_size

    def features(self, X: Any = None) -> np.ndarray:
        """Normalised posterior features (N, width) of `X` (the training series when None);
        `features(A) @ features(B).T` is the unnormalised TCK."""
        m = self._fitted()
        if X is None:
            if self._train is None:
                raise ValueError("no training features: pass X")
            return self._train
        return m.features(as_float(X, "X", ndim=3))

    def kernel(self, X: Any = None, Y: Any = None, normalize: bool = True) -> np.ndarray:
        """TCK between the series `X` and `Y` (each the training series when None). With
        `normalize` it is divided by the ensemble size, so `K(x, x) = 1` (the trainer's
        unit-diagonal TCK)."""
        fx = self.features(X)
        fy = fx if Y is None and X is None else self.features(Y)
        k = fx @ fy.T
        return k / self.ensemble_size if normalize else k

    def to_json(self) -> str:
        """The fitted model as JSON (the format the Rust crate and the CLI read)."""
        return self._fitted().to_json()

    @classmethod
    def from_json(cls, s: str) -> "Tck":
        """A model written by `to_json` (features of new series only; no training features)."""
        t = cls()
        t._model = _unioma.TckModel.from_json(s)
        return t


def consensus(
    kernels: Any,
    weights: Any,
    size: Optional[int] = None,
    iters: int = 5,
    gw_max_iter: int = 10_000,
    threads: Optional[int] = None,
    start: str = "product",
) -> np.ndarray:
    """The consensus `C*` of UniOMA's stage 1: the weighted GW barycenter (`size` points,
    default the first kernel's size) of the input kernels, uniform marginals, couplings
    warm-started across the `iters` outer iterations. `start="pairing"` starts every coupling
    at the pairing of samples (`I / N`; each kernel must have `size` points), as the trainer's
    `structure.barycenter_couplings = "solved"` does; `"product"` at `p qᵀ`."""
    ks = [as_float(k, f"kernels[{i}]", ndim=2) for i, k in enumerate(kernels)]
    if not ks:
        raise ValueError("kernels is empty")
    w = [real(x, "weights") for x in weights]
    n = ks[0].shape[0] if size is None else count(size, "size")
    if start not in ("product", "pairing"):
        raise ValueError(f"unknown start '{start}' (expected 'product' or 'pairing')")
    starts = None
    if start == "pairing":
        for i, k in enumerate(ks):
            if k.shape[0] != n:
                raise ValueError(
                    f"start='pairing' needs every kernel to have size={n} points; kernels[{i}] has {k.shape[0]}"
                )
        starts = [np.eye(n) / n for _ in ks]
    return _unioma.consensus(
        ks, w, n, count(iters, "iters"), count(gw_max_iter, "gw_max_iter"),
        None if threads is None else count(threads, "threads"), starts,
    )
