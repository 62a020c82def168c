"""unioma: fast Gromov–Wasserstein (POT-compatible calls), batched GW, kernels for
structure-aware multimodal alignment, datasets in unioma's format (`unioma.data`), and the
UniOMA structural term for PyTorch (`unioma.torch`, imported only on demand, needs torch)."""

from . import data, gromov, kernels
from ._unioma import __version__

__all__ = ["data", "gromov", "kernels", "__version__"]
