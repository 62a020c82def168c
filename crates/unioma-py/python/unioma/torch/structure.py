"""The pieces of the structural term, for loops that assemble their own (`UniOMA` is all of it).

`GWStructureLoss` builds the embedding kernel `K_z` as the Rust trainer does, solves the GW
coupling between the consensus `C*` and `K_z` with the Rust solver on CPU (detached: only the
two N x N matrices leave the device), and returns the square-loss GW value at that fixed
coupling as a torch expression, so gradients flow into the embeddings (and into `C*` when it
requires grad) on whatever device they live. By the envelope theorem this is the gradient of
the optimal GW value wherever the optimal coupling is unique.
"""

from __future__ import annotations

import functools
from typing import Any, Optional, Sequence, Tuple

import numpy as np

try:
    import torch
except ImportError as e:  # pragma: no cover - exercised only without torch
    raise ImportError("unioma.torch needs PyTorch: pip install torch") from e

from .. import _unioma
from .. import kernels as _kernels
from .._arrays import count, finite

__all__ = [
    "GWStructureLoss",
    "consensus",
    "embedding_kernel",
    "fixed_coupling_gw",
    "solve_coupling",
]


@functools.lru_cache(maxsize=16)
def _upper(n: int) -> Tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(n, 1)


def _median_off_diagonal(d2: torch.Tensor) -> float:
    """The trainer's median: the element at position len // 2 of the sorted `N (N - 1) / 2`
    entries above the diagonal (a selection on the host, no sort)."""
    n = d2.shape[0]
    if n < 2:
        return 1.0
    upper = d2.detach().to("cpu", torch.float64).numpy()[_upper(n)]
    k = upper.size // 2
    return float(np.partition(upper, k)[k])


def embedding_kernel(z: torch.Tensor, kernel: str = "rbf", gamma_max: float = 16.0) -> torch.Tensor:
    """`K_z` of (N, d) embeddings, in the graph, exactly as `unioma_train::structure`:
    rows are L2-normalised; `rbf`: `exp(-gamma |z_i - z_j|²)` with
    `gamma = min(1 / median(d²), gamma_max)` from detached values; `cosine`: `(1 + cos) / 2`."""
    if not isinstance(z, torch.Tensor):
        raise TypeError(f"z must be a torch tensor, got {type(z).__name__}")
    if z.is_complex():
        raise TypeError(f"z must be real, got a {z.dtype} tensor")
    if z.dim() != 2:
        raise ValueError(f"z must be (N, d), got shape {tuple(z.shape)}")
    if kernel not in ("rbf", "cosine"):
        raise ValueError(f"unknown embedding kernel '{kernel}' (expected 'rbf' or 'cosine')")
    gamma_max = finite(gamma_max, "gamma_max", positive=True)
    if not bool(torch.isfinite(z.detach()).all()):
        raise ValueError("z holds NaN or infinite values")
    # The norm's backward is 0 at a zero row, where `sqrt` of a sum of squares gives NaN.
    zn = z / torch.linalg.vector_norm(z, dim=1, keepdim=True).clamp_min(1e-12)
    g = zn @ zn.T
    if kernel == "cosine":
        return (g + 1.0) / 2.0
    d2 = (2.0 - 2.0 * g).clamp_min(0.0)
    med = _median_off_diagonal(d2)
    gamma = min(1.0 / max(med, 1e-12), float(gamma_max))
    return torch.exp(-gamma * d2)


def _cpu64(x: Any, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        if x.is_complex():
            raise TypeError(f"{name} must be real, got a {x.dtype} tensor")
        return x.detach().to("cpu", torch.float64).numpy()
    a = np.asarray(x)
    if a.dtype.kind not in "fiub":
        raise TypeError(f"{name} must be a real float or integer array, got dtype {a.dtype}")
    a = a.astype(np.float64, copy=False)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-d matrix, got shape {a.shape}")
    return a


def solve_coupling(
    C: Any, K: Any, max_iter: int = 10_000, G0: Any = None
) -> np.ndarray:
    """The exact square-loss GW coupling between `C` (N x N) and `K` (M x M), uniform
    marginals, solved by the Rust solver on detached float64 CPU copies (both symmetrised:
    float32 products on a GPU are symmetric only up to round-off)."""
    c, k = _cpu64(C, "C"), _cpu64(K, "K")
    for name, m in (("C", c), ("K", k)):
        if m.ndim != 2 or m.shape[0] != m.shape[1]:
            raise ValueError(f"{name} must be a square matrix, got shape {m.shape}")
    c, k = 0.5 * (c + c.T), 0.5 * (k + k.T)
    g0 = None if G0 is None else _cpu64(G0, "G0")
    plan, _, _, _ = _unioma.gw(
        c, k, None, None, "square_loss", True, count(max_iter, "max_iter"), 1e-9, 1e-9, g0
    )
    return plan


def fixed_coupling_gw(C: torch.Tensor, K: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """Square-loss `GW(T) = sum_ijkl (C_ik - K_jl)² T_ij T_kl` at a fixed coupling `T`, as a
    torch expression (marginals are `T`'s own): `<C², p pᵀ> + <K², q qᵀ> - 2 <C, T K Tᵀ>`."""
    if C.dim() != 2 or K.dim() != 2 or T.dim() != 2 or tuple(T.shape) != (C.shape[0], K.shape[0]):
        raise ValueError(
            f"fixed_coupling_gw: T must be (C rows, K rows) = ({C.shape[0]}, {K.shape[0]}) for "
            f"C {tuple(C.shape)} and K {tuple(K.shape)}, got {tuple(T.shape)}"
        )
    p, q = T.sum(dim=1), T.sum(dim=0)
    return (
        (C * C * torch.outer(p, p)).sum()
        + (K * K * torch.outer(q, q)).sum()
        - 2.0 * (C * (T @ K @ T.T)).sum()
    )


class GWStructureLoss(torch.nn.Module):
    """`d = GW(C*, K_z)` with the coupling solved in Rust and held fixed.

    Args:
        kernel: embedding kernel, `rbf` (median heuristic, gamma capped) or `cosine`.
        gamma_max: cap of the RBF gamma (the trainer's `embedding_gamma_max`, 16).
        max_iter: Frank–Wolfe iterations of each coupling solve.

    `forward(cstar, z)` takes the consensus (N x N, tensor or array, any device) and the
    embeddings (N x d) and returns a scalar tensor on `z`'s device and dtype. The last
    coupling and kernel are kept in `self.last_plan` / `self.last_kernel` (detached).
    """

    def __init__(self, kernel: str = "rbf", gamma_max: float = 16.0, max_iter: int = 10_000):
        super().__init__()
        if kernel not in ("rbf", "cosine"):
            raise ValueError(f"unknown embedding kernel '{kernel}' (expected 'rbf' or 'cosine')")
        self.kernel = kernel
        self.gamma_max = finite(gamma_max, "gamma_max", positive=True)
        self.max_iter = count(max_iter, "max_iter")
        self.last_plan: Optional[torch.Tensor] = None
        self.last_kernel: Optional[torch.Tensor] = None

    def forward(self, cstar: Any, z: torch.Tensor) -> torch.Tensor:
        k = embedding_kernel(z, self.kernel, self.gamma_max)
        if not isinstance(cstar, torch.Tensor):
            cstar = torch.as_tensor(_cpu64(cstar, "cstar"), device=z.device)
        elif cstar.is_complex():
            raise TypeError(f"cstar must be real, got a {cstar.dtype} tensor")
        c = cstar.to(device=z.device, dtype=k.dtype)
        if c.dim() != 2 or c.shape[0] != c.shape[1]:
            raise ValueError(f"cstar must be square, got shape {tuple(c.shape)}")
        plan = solve_coupling(c, k, self.max_iter)
        t = torch.as_tensor(plan, device=z.device, dtype=k.dtype)
        self.last_plan = t.detach()
        self.last_kernel = k.detach()
        return fixed_coupling_gw(c, k, t)


def consensus(
    kernels: Sequence[Any],
    weights: Any,
    size: Optional[int] = None,
    iters: int = 5,
    gw_max_iter: int = 10_000,
    threads: Optional[int] = None,
    start: str = "product",
) -> torch.Tensor:
    """The consensus `C*`: the weighted GW barycenter of the input kernels (tensors or arrays),
    as the trainer's stage 1 (uniform marginals, warm-started couplings, `iters` outer
    iterations; `start="pairing"`: every coupling starts at the pairing of samples, as the
    trainer's). `weights` may be a tensor (e.g. learned modality weights; detached; a
    float32/float16 tensor summing to 1 within 1e-5 is renormalised in float64).
    Returns a float64 CPU tensor."""
    ks = [_cpu64(k, f"kernels[{i}]") for i, k in enumerate(kernels)]
    if isinstance(weights, torch.Tensor):
        w = weights.detach().cpu().double()
        # A float32 softmax sums to 1 only to ~1e-7: renormalise such tensors in float64
        # (a sum farther off is passed on, and refused, as given).
        if weights.dtype != torch.float64 and abs(float(w.sum()) - 1.0) < 1e-5:
            w = w / w.sum()
        weights = w.tolist()
    c = _kernels.consensus(
        ks, weights, size=size, iters=iters, gw_max_iter=gw_max_iter, threads=threads, start=start
    )
    return torch.from_numpy(c)
