"""Type stubs of the compiled module (crates/unioma-py/src/lib.rs). Prefer the documented
wrappers in unioma.gromov / unioma.kernels / unioma.torch; these take NumPy arrays only."""

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
import numpy.typing as npt

_F = npt.NDArray[np.float64]
_In = npt.NDArray[np.floating]

__version__: str

def gw(
    c1: _In,
    c2: _In,
    p: Optional[_In] = None,
    q: Optional[_In] = None,
    loss: str = "square_loss",
    symmetric: Optional[bool] = None,
    max_iter: int = 10000,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    g0: Optional[_In] = None,
) -> Tuple[_F, float, int, bool]: ...
def entropic_gw(
    c1: _In,
    c2: _In,
    p: Optional[_In] = None,
    q: Optional[_In] = None,
    loss: str = "square_loss",
    epsilon: float = 0.1,
    symmetric: Optional[bool] = None,
    solver: str = "PGD",
    max_iter: int = 1000,
    tol: float = 1e-9,
    g0: Optional[_In] = None,
) -> Tuple[_F, float, int, bool]: ...
def lowrank_gw(
    xs: _In,
    xt: _In,
    a: Optional[_In] = None,
    b: Optional[_In] = None,
    rank: Optional[int] = None,
    reg: float = 0.0,
    alpha: float = 1e-10,
    gamma_init: str = "rescale",
    rescale_cost: bool = True,
    stop_thr: float = 1e-4,
    max_iter: int = 1000,
    stop_thr_dykstra: float = 1e-3,
    max_iter_dykstra: int = 10000,
    seed: int = 49,
    q0: Optional[_In] = None,
    r0: Optional[_In] = None,
    g0: Optional[_In] = None,
) -> Tuple[_F, _F, _F, float, float, float, int, bool, int]: ...
def barycenter(
    cs: Sequence[_In],
    ps: Optional[Sequence[_In]],
    weights: Sequence[float],
    size: int,
    init: Optional[_In],
    loss: str = "square_loss",
    max_iter: int = 1000,
    tol: float = 1e-9,
    warm: bool = False,
    threads: Optional[int] = None,
) -> Tuple[_F, float, List[float], List[_F], int, bool]: ...
def fgw_barycenter(
    cs: Sequence[_In],
    ys: Sequence[_In],
    ps: Optional[Sequence[_In]],
    weights: Sequence[float],
    p: Optional[_In],
    init_c: _In,
    init_x: _In,
    alpha: float = 0.5,
    loss: str = "square_loss",
    symmetric: Optional[bool] = True,
    max_iter: int = 100,
    tol: float = 1e-9,
    stop: str = "barycenter",
    warm: bool = False,
    fixed_structure: bool = False,
    fixed_features: bool = False,
) -> Tuple[_F, _F, List[_F], List[float], List[Tuple[float, float]], List[float], int, bool]: ...
def consensus(
    kernels: Sequence[_In],
    weights: Sequence[float],
    size: int,
    iters: int = 5,
    gw_max_iter: int = 10000,
    threads: Optional[int] = None,
    starts: Optional[Sequence[Optional[_In]]] = None,
) -> _F: ...
def input_consensus(
    features: Sequence[_In],
    kinds: Sequence[str],
    names: Sequence[str],
    size: int,
    weights: Sequence[float],
    solved: bool = True,
    iters: int = 5,
    gw_max_iter: int = 1000,
    threads: Optional[int] = None,
) -> _F: ...
def input_consensus_start(
    features: Sequence[_In],
    kinds: Sequence[str],
    names: Sequence[str],
    size: int,
    weights: Sequence[float],
    solved: bool = True,
    iters: int = 5,
    gw_max_iter: int = 1000,
    threads: Optional[int] = None,
) -> PendingConsensus: ...

class PendingConsensus:
    def done(self) -> bool: ...
    def result(self) -> _F: ...

def gw_pairwise(
    cs: Sequence[_In],
    ps: Optional[Sequence[Optional[_In]]] = None,
    loss: str = "square_loss",
    symmetric: Optional[bool] = None,
    max_iter: int = 10000,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    threads: Optional[int] = None,
) -> _F: ...
def gw_batch(
    pairs: List[tuple],
    loss: str = "square_loss",
    symmetric: Optional[bool] = None,
    max_iter: int = 10000,
    tol_rel: float = 1e-9,
    tol_abs: float = 1e-9,
    threads: Optional[int] = None,
) -> List[Tuple[float, _F]]: ...
def fixed_plan_gradients(
    c1: _In, c2: _In, plan: _In, loss: str = "square_loss"
) -> Tuple[float, _F, _F]: ...
def rbf(x: _In, gamma: Optional[float] = None, standardize: bool = False) -> Tuple[_F, float]: ...
def unit_gram(f: _In) -> _F: ...
def entropic_plan(cost: _In, eps: float, max_iter: int = 1000, tol: float = 1e-9) -> Tuple[_F, int, bool]: ...
def standardize(train: _In, xs: Sequence[_In]) -> List[_F]: ...
def pooled_pixels(x: _In, factor: int) -> _F: ...

class DatasetHandle:
    @staticmethod
    def open(dir: str) -> "DatasetHandle": ...
    def manifest_json(self) -> str: ...
    def fingerprint(self) -> str: ...
    def load(self, split: str) -> Tuple[Dict[str, Any], Dict[str, Any]]: ...

def cka(k1: _In, k2: _In) -> float: ...
def knn_overlap(k1: _In, k2: _In, k: int = 10) -> float: ...
def _check_memory(what: str, bytes: float) -> None: ...
def _borrows(a: _In) -> bool: ...
def _marginal_tol() -> float: ...

class TckModel:
    @staticmethod
    def fit(
        x: _In,
        components: Optional[int] = None,
        randomisations: int = 30,
        min_n: float = 0.8,
        min_v: Optional[int] = None,
        max_v: Optional[int] = None,
        min_t: int = 6,
        max_t: Optional[int] = None,
        iterations: int = 20,
        seed: int = 0,
    ) -> Tuple["TckModel", _F]: ...
    def features(self, x: _In) -> _F: ...
    @property
    def ensemble_size(self) -> int: ...
    @property
    def width(self) -> int: ...
    @property
    def shape(self) -> Tuple[int, int]: ...
    def to_json(self) -> str: ...
    @staticmethod
    def from_json(s: str) -> "TckModel": ...
