"""Gathering a batch that is split across `torch.distributed` processes, with gradients.

Every rank computes the GW term over the global batch; `all_gather` concatenates the ranks'
shards in rank order, and its backward sums the ranks' gradients of the gathered tensor before
each rank keeps the rows of its own shard. With the same loss on every rank and DDP averaging
parameter gradients over the `R` ranks, the parameters then get the gradient of the global-batch
loss: each rank's shard receives `R` times its share, and DDP divides by `R`.
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence, Tuple

import torch
import torch.distributed as dist

__all__ = ["all_gather", "collective_device", "gather_ints", "world"]


def world(group: Any = None) -> Tuple[int, int]:
    """`(world size, rank)` of `group` (default: the whole world), `(1, 0)` when
    `torch.distributed` is not initialised."""
    if not (dist.is_available() and dist.is_initialized()):
        return 1, 0
    return dist.get_world_size(group), dist.get_rank(group)


class _AllGather(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, group: Any) -> torch.Tensor:  # type: ignore[override]
        size, rank = world(group)
        ctx.group, ctx.rank, ctx.rows = group, rank, x.shape[0]
        parts = [torch.empty_like(x) for _ in range(size)]
        dist.all_gather(parts, x.contiguous(), group=group)
        return torch.cat(parts, dim=0)

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> Tuple[torch.Tensor, None]:  # type: ignore[override]
        grad = grad.contiguous().clone()
        dist.all_reduce(grad, op=dist.ReduceOp.SUM, group=ctx.group)
        lo = ctx.rank * ctx.rows
        return grad[lo : lo + ctx.rows], None


def collective_device(group: Any = None) -> torch.device:
    """Where small tensors for collectives live: the current CUDA device under NCCL (which
    takes only CUDA tensors), else the CPU."""
    if world(group)[0] > 1 and dist.get_backend(group) == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def gather_ints(values: Sequence[int], group: Any = None) -> List[List[int]]:
    """Every rank's `values` (the same count on every rank), in rank order."""
    size, _ = world(group)
    mine = torch.tensor(list(values), dtype=torch.int64, device=collective_device(group))
    if size == 1:
        return [mine.tolist()]
    parts = [torch.zeros_like(mine) for _ in range(size)]
    dist.all_gather(parts, mine, group=group)
    return [p.tolist() for p in parts]


def _check_rows(rows: int, what: str, group: Any) -> None:
    counts = [r[0] for r in gather_ints([rows], group)]
    if len(set(counts)) != 1:
        raise ValueError(
            f"{what}: the ranks hold batches of different sizes {counts}; "
            "every rank must hold the same number of samples (drop_last=True in the sampler)"
        )


def all_gather(x: torch.Tensor, group: Optional[Any] = None) -> torch.Tensor:
    """The rows of `x` from every rank of `group`, concatenated in rank order; the identity
    without `torch.distributed`. Gradients flow back to each rank's own rows (summed over the
    ranks' losses). Every rank must hold the same number of rows (else `ValueError`) and call
    it in the same order.

    >>> z_global = all_gather(encoder(x_local))   # (R * B, d) on every rank
    """
    size, _ = world(group)
    if size == 1:
        return x
    _check_rows(x.shape[0], "all_gather", group)
    if x.requires_grad:
        return _AllGather.apply(x, group)
    parts = [torch.empty_like(x) for _ in range(size)]
    dist.all_gather(parts, x.contiguous(), group=group)
    return torch.cat(parts, dim=0)
