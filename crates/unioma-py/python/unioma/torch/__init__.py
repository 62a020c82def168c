"""UniOMA for PyTorch training loops (needs `torch`).

- `UniOMA`: the trainer's whole structural term as one module (input kernels, the consensus
  `C*` weighted by the learned lambda, the GW terms at held or solved couplings, the relative
  alpha, lambda's own update), data-parallel under `torch.distributed`;
- `GWStructureLoss`, `consensus`, `embedding_kernel`, `fixed_coupling_gw`, `solve_coupling`:
  its pieces, for loops that build their own;
- `all_gather`: a batch split across ranks, gathered with gradients;
- `losses`: the trainer's six contrastive objectives as torch functions.
"""

try:
    import torch as _torch  # noqa: F401
except ImportError as e:  # pragma: no cover - exercised only without torch
    raise ImportError("unioma.torch needs PyTorch: pip install torch") from e

from . import losses
from .distributed import all_gather
from .module import INPUT_KERNELS, UniOMA, UniOMAOutput
from .structure import (
    GWStructureLoss,
    consensus,
    embedding_kernel,
    fixed_coupling_gw,
    solve_coupling,
)

__all__ = [
    "UniOMA",
    "UniOMAOutput",
    "INPUT_KERNELS",
    "GWStructureLoss",
    "all_gather",
    "losses",
    "consensus",
    "embedding_kernel",
    "fixed_coupling_gw",
    "solve_coupling",
]
