"""The trainer's six contrastive objectives as torch functions (`docs/objectives.md`), so that
"+GW" (`UniOMA`) composes with any of them: pass the objective's value as `contrastive_loss`.

Embeddings are `(N, d)` tensors, one per modality, paired by row; `scale` is the logit scale
`sigma` (CLIP's `exp(min(log_scale, ln max_logit_scale))`, `logit_scale` builds it; for GRAM and
TRIANGLE `1 / tau`). Each function returns a scalar tensor in the graph.

>>> log_scale = torch.nn.Parameter(torch.tensor(math.log(1 / 0.07)))
>>> lc = pairwise(zs, logit_scale(log_scale))
>>> out = term(features, zs, lc)            # Pairwise + GW
"""

from __future__ import annotations

import math
import numbers
from typing import List, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .. import _unioma

__all__ = [
    "logit_scale",
    "clip",
    "pairwise",
    "mip",
    "symile",
    "gram",
    "gram_volumes",
    "triangle",
    "triangle_areas",
    "nt_xent",
    "comm",
    "pairwise_ot",
]


def _unit(z: torch.Tensor) -> torch.Tensor:
    """Rows scaled to unit L2 norm (zero rows stay zero), as `objectives::l2_normalise`. The
    norm's own backward is 0 at a zero row (`sqrt` of a sum of squares would give NaN there,
    which a dead ReLU output is enough to reach)."""
    return z / torch.linalg.vector_norm(z, dim=1, keepdim=True).clamp_min(1e-12)


def _finite(z: torch.Tensor, what: str) -> None:
    if not bool(torch.isfinite(z.detach()).all()):
        raise ValueError(f"{what} holds NaN or infinite values")


def _check(zs: Sequence[torch.Tensor], what: str, minimum: int = 2) -> None:
    if len(zs) < minimum:
        raise ValueError(f"{what} needs at least {minimum} modalities, got {len(zs)}")
    for m, z in enumerate(zs):
        if not isinstance(z, torch.Tensor) or z.dim() != 2:
            raise ValueError(f"{what}: embeddings[{m}] must be an (N, d) tensor")
    shapes = [tuple(z.shape) for z in zs]
    if len(set(shapes)) != 1:
        raise ValueError(f"{what}: the modalities' embeddings must have one shape, got {shapes}")
    if shapes[0][0] == 0 or shapes[0][1] == 0:
        raise ValueError(f"{what}: the embeddings are empty, shape {shapes[0]}")
    for m, z in enumerate(zs):
        _finite(z, f"{what}: embeddings[{m}]")


def _positive(x, name: str, dtype: torch.dtype = torch.float64) -> None:
    """A positive number or scalar tensor (a logit scale, a temperature), finite in `dtype`
    (the embeddings')."""
    v = float(x.detach()) if isinstance(x, torch.Tensor) else float(x)
    if not (math.isfinite(v) and 0 < v <= torch.finfo(dtype).max):
        raise ValueError(f"{name} must be positive and finite in {dtype}, got {v}")


def _anchor(anchor, m: int, what: str) -> int:
    if isinstance(anchor, bool) or not isinstance(anchor, numbers.Integral) or not 0 <= anchor < m:
        raise ValueError(f"{what}: anchor must be a modality index in 0..{m - 1}, got {anchor!r}")
    return int(anchor)


def _sce(logits: torch.Tensor, smoothing: float = 0.0) -> torch.Tensor:
    """`[CE(L) + CE(Lᵀ)] / 2` with the targets on the diagonal."""
    t = torch.arange(logits.shape[0], device=logits.device)
    return (F.cross_entropy(logits, t, label_smoothing=smoothing)
            + F.cross_entropy(logits.T, t, label_smoothing=smoothing)) / 2


def logit_scale(log_scale: torch.Tensor, max_logit_scale: float = 100.0) -> torch.Tensor:
    """`exp(min(log_scale, ln max_logit_scale))`: clamped when read (above the cap the
    parameter gets no gradient), as the trainer."""
    if not (math.isfinite(max_logit_scale) and max_logit_scale > 0):
        raise ValueError(f"max_logit_scale must be positive and finite, got {max_logit_scale}")
    if not bool(torch.isnan(log_scale.detach()).logical_not().all()):
        raise ValueError("log_scale is NaN")
    return log_scale.clamp(max=math.log(max_logit_scale)).exp()


def clip(a: torch.Tensor, b: torch.Tensor, scale) -> torch.Tensor:
    """Symmetric CLIP loss of one pair, `SCE(sigma â b̂ᵀ)`."""
    _check([a, b], "clip")
    _positive(scale, "scale", a.dtype)
    return _clip(a, b, scale)


def _clip(a: torch.Tensor, b: torch.Tensor, scale) -> torch.Tensor:
    return _sce(scale * _unit(a) @ _unit(b).T)


def pairwise(zs: Sequence[torch.Tensor], scale, reduction: str = "sum") -> torch.Tensor:
    """Pairwise (CMC, full graph): `sum_{a<b} CLIP(a, b)` (`reduction="mean"`: the mean)."""
    _check(zs, "pairwise")
    _positive(scale, "scale", zs[0].dtype)
    return _pairwise(zs, scale, reduction)


def _pairwise(zs: Sequence[torch.Tensor], scale, reduction: str) -> torch.Tensor:
    """`pairwise` on checked embeddings."""
    if reduction not in ("sum", "mean"):
        raise ValueError(f"unknown reduction '{reduction}' (expected 'sum' or 'mean')")
    pairs = [(a, b) for a in range(len(zs)) for b in range(a + 1, len(zs))]
    total = sum(_clip(zs[a], zs[b], scale) for a, b in pairs)
    return total / len(pairs) if reduction == "mean" else total


def mip(zs: Sequence[torch.Tensor]) -> torch.Tensor:
    """Multilinear inner product of row i of every modality, `(N,)`."""
    prod = zs[0]
    for z in zs[1:]:
        prod = prod * z
    return prod.sum(dim=1)


def symile(
    zs: Sequence[torch.Tensor],
    scale,
    negatives: str = "n",
    normalise: bool = True,
    permutations: Optional[Sequence[Sequence[Sequence[int]]]] = None,
    generator: Optional[torch.Generator] = None,
) -> torch.Tensor:
    """Symile, mean over anchors. `negatives="n"`: for anchor a, column j pairs `z^a_i` with the
    elementwise product of the other modalities' rows `permutations[a][b][j]` (drawn from
    `generator` when not given), the diagonal replaced by the positive MIP; `"n_squared"`: all
    `N^(M-1)` tuples (refused above `2^22` logits per anchor)."""
    _check(zs, "symile")
    _positive(scale, "scale", zs[0].dtype)
    zs = [_unit(z) for z in zs] if normalise else list(zs)
    m, n = len(zs), zs[0].shape[0]
    if permutations is not None:
        if len(permutations) != m:
            raise ValueError(f"symile: permutations has {len(permutations)} entries for {m} modalities")
        for a in range(m):
            for b in range(m):
                if b == a:
                    continue
                p = permutations[a][b]
                if len(p) != n or any(not 0 <= int(i) < n for i in p):
                    raise ValueError(f"symile: permutations[{a}][{b}] must hold {n} row indices in 0..{n - 1}")
    if negatives == "n_squared":
        if float(n) ** m > float(1 << 22):
            raise ValueError(f"symile n_squared needs N^M = {n}^{m} logits per anchor, above 2^22")
        total = 0.0
        for a in range(m):
            combos, stride = None, 0
            for b in range(m):
                if b == a:
                    continue
                if combos is None:
                    combos, stride = zs[b], 1
                else:
                    k = combos.shape[0]
                    stride = stride * n + 1
                    combos = (combos.reshape(k, 1, -1) * zs[b].reshape(1, n, -1)).reshape(k * n, -1)
            logits = scale * zs[a] @ combos.T
            target = torch.arange(n, device=logits.device) * stride
            total = total + F.cross_entropy(logits, target)
        return total / m
    if negatives != "n":
        raise ValueError(f"unknown negatives '{negatives}' (expected 'n' or 'n_squared')")
    positive = mip(zs)
    eye = torch.eye(n, dtype=zs[0].dtype, device=zs[0].device)
    target = torch.arange(n, device=zs[0].device)
    total = 0.0
    for a in range(m):
        others = None
        for b in range(m):
            if b == a:
                continue
            if permutations is not None:
                idx = torch.as_tensor(list(permutations[a][b]), device=zs[0].device)
            else:
                idx = torch.randperm(n, generator=generator).to(zs[0].device)
            zb = zs[b][idx]
            others = zb if others is None else others * zb
        logits = zs[a] @ others.T
        logits = logits * (1 - eye) + eye * positive.unsqueeze(0)
        total = total + F.cross_entropy(scale * logits, target)
    return total / m


def gram_volumes(anchor: torch.Tensor, others: Sequence[torch.Tensor], eps: float = 1e-6) -> torch.Tensor:
    """`V_ij = sqrt(|det G_ij| + eps)`, `G_ij` the Gram matrix of `(anchor_i, z^b_j for b in
    others)` (unit rows expected); Gaussian elimination with pivots floored at 1e-12."""
    if not (math.isfinite(eps) and eps >= 0):
        raise ValueError(f"gram_volumes: eps must be finite and >= 0, got {eps}")
    k = len(others) + 1
    grid: List[List[torch.Tensor]] = [[anchor.square().sum(dim=1, keepdim=True)] + [anchor @ z.T for z in others]]
    for r, zr in enumerate(others):
        grid.append([grid[0][r + 1]] + [(zr * zc).sum(dim=1).unsqueeze(0) for zc in others])
    det = None
    for p in range(k):
        pivot = grid[p][p].clamp_min(1e-12)
        for row in grid[p + 1:]:
            f = row[p] / pivot
            for c in range(p + 1, k):
                row[c] = row[c] - f * grid[p][c]
        det = pivot if det is None else det * pivot
    return (det.abs() + eps).sqrt()


def gram(zs: Sequence[torch.Tensor], scale, anchor: int = 0, label_smoothing: float = 0.1,
         eps: float = 1e-6) -> torch.Tensor:
    """GRAM: `SCE(-sigma V, label_smoothing)` with `V` the volumes of the anchor (index
    `anchor`) and the other modalities (unit rows)."""
    _check(zs, "gram")
    _positive(scale, "scale", zs[0].dtype)
    anchor = _anchor(anchor, len(zs), "gram")
    zs = [_unit(z) for z in zs]
    others = [z for i, z in enumerate(zs) if i != anchor]
    return _sce(-scale * gram_volumes(zs[anchor], others, eps), label_smoothing)


def triangle_areas(t: torch.Tensor, v: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """`area_ij = (|u|² |w|² - (u·w)²) / 2`, `u = t_i - v_j`, `w = t_i - a_j`, unit rows."""
    tv, ta = t @ v.T, t @ a.T
    va = (v * a).sum(dim=1).unsqueeze(0)
    uu, ww = 2 - 2 * tv, 2 - 2 * ta
    uw = 1 - tv - ta + va
    return (uu * ww - uw.square()) / 2


def triangle(zs: Sequence[torch.Tensor], scale, anchor: int = 0, label_smoothing: float = 0.1) -> torch.Tensor:
    """TRIANGLE (exactly three modalities): `SCE(-sigma area, label_smoothing)`."""
    _check(zs, "triangle")
    if len(zs) != 3:
        raise ValueError(f"triangle takes exactly 3 modalities, got {len(zs)}; use gram for any M")
    _positive(scale, "scale", zs[0].dtype)
    anchor = _anchor(anchor, 3, "triangle")
    zs = [_unit(z) for z in zs]
    v, a = [z for i, z in enumerate(zs) if i != anchor]
    return _sce(-scale * triangle_areas(zs[anchor], v, a), label_smoothing)


def nt_xent(a: torch.Tensor, b: torch.Tensor, tau: float) -> torch.Tensor:
    """NT-Xent between the rows of `a` and `b`: the `2N x 2N` cosine similarity over `tau`,
    self-similarities masked, positives `a_i`, `b_i`."""
    _check([a, b], "nt_xent")
    _positive(tau, "tau", a.dtype)
    n = a.shape[0]
    x = _unit(torch.cat([a, b], dim=0))
    sim = x @ x.T / tau - 1e9 * torch.eye(2 * n, dtype=x.dtype, device=x.device)
    target = (torch.arange(2 * n, device=x.device) + n) % (2 * n)
    return F.cross_entropy(sim, target)


def comm(view1: Sequence[torch.Tensor], view2: Sequence[torch.Tensor], tau: float = 0.07) -> torch.Tensor:
    """CoMM's loss on given fused embeddings of two augmented views, each `[z_1, ..., z_M,
    z_all]`: `1/(M+1) sum_i [NTXent(z'_i, z''_all) + NTXent(z''_i, z'_all)] / 2`."""
    if len(view1) != len(view2) or len(view1) < 2:
        raise ValueError(f"comm needs two views of M + 1 >= 2 embeddings each, got {len(view1)} and {len(view2)}")
    _check(list(view1) + list(view2), "comm")
    k = len(view1)
    total = sum((nt_xent(view1[i], view2[-1], tau) + nt_xent(view2[i], view1[-1], tau)) / 2 for i in range(k))
    return total / k


def pairwise_ot(zs: Sequence[torch.Tensor], scale, epsilon: float = 0.05, weight: float = 1.0,
                reduction: str = "sum") -> torch.Tensor:
    """Pairwise-OT (a reading of OTLC): Pairwise plus `weight * sum_{a<b} <T_ab, C_ab>` with
    `C_ab = 1 - cos(z^a_i, z^b_j)` and `T_ab` its entropic plan (uniform marginals, `epsilon`,
    log-domain Sinkhorn in Rust, held fixed)."""
    _check(zs, "pairwise_ot")
    _positive(scale, "scale", zs[0].dtype)
    if not (epsilon > 0 and math.isfinite(epsilon)):
        raise ValueError(f"epsilon must be positive, got {epsilon}")
    if not (weight >= 0 and math.isfinite(weight)):
        raise ValueError(f"weight must be finite and >= 0, got {weight}")
    r = 0.0
    for a in range(len(zs)):
        for b in range(a + 1, len(zs)):
            cost = 1 - _unit(zs[a]) @ _unit(zs[b]).T
            plan, _, _ = _unioma.entropic_plan(cost.detach().to("cpu", torch.float64).numpy(), float(epsilon))
            r = r + (torch.as_tensor(np.asarray(plan), dtype=cost.dtype, device=cost.device) * cost).sum()
    return _pairwise(zs, scale, reduction) + weight * r
