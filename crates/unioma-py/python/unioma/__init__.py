"""unioma: fast Gromov–Wasserstein (POT-compatible calls), batched GW, kernels for
structure-aware multimodal alignment, and the UniOMA structural term for PyTorch
(`unioma.torch`, imported only on demand, needs torch)."""

from . import gromov, kernels
from ._unioma import __version__

__all__ = ["gromov", "kernels", "__version__"]
