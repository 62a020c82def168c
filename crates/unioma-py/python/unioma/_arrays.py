"""Argument conversion shared by the Python modules (no solver logic here)."""

from __future__ import annotations

import math
import numbers
import warnings
from typing import Any, Optional

import numpy as np

_OTHER_BACKENDS = ("torch", "jax", "jaxlib", "cupy", "tensorflow")


def backend_of(x: Any) -> Optional[str]:
    """The array library of a non-NumPy array, if it is one POT would dispatch to."""
    root = type(x).__module__.split(".")[0]
    return root if root in _OTHER_BACKENDS else None


def as_float(x: Any, name: str, *, ndim: Optional[int] = None) -> np.ndarray:
    """`x` as a float32/float64 ndarray without copying where it already is one (any order).

    Integer and boolean arrays become float64 (the caller casts results back as POT does);
    other backends' tensors raise `NotImplementedError` (they would come back as NumPy).
    """
    b = backend_of(x)
    if b is not None:
        raise NotImplementedError(
            f"{name} is a {b} tensor: unioma.gromov takes NumPy arrays only (POT would return "
            f"a {b} tensor); convert with .numpy() or use unioma.torch for autograd"
        )
    a = np.asarray(x)
    if a.dtype == np.float64 or a.dtype == np.float32:
        pass
    elif a.dtype.kind in "iub":
        a = a.astype(np.float64)
    else:
        raise TypeError(f"{name} must be a real float or integer array, got dtype {a.dtype}")
    if ndim is not None and a.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-d, got shape {a.shape}")
    return a


def opt_float(x: Any, name: str, *, ndim: Optional[int] = None) -> Optional[np.ndarray]:
    return None if x is None else as_float(x, name, ndim=ndim)


def count(x: Any, name: str, *, minimum: int = 1) -> int:
    """A positive iteration count given as int or integral float (POT's `max_iter=1e4`)."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a number, got {type(x).__name__}")
    if not float(x).is_integer() or x < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {x}")
    return int(x)


def real(x: Any, name: str) -> float:
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(x).__name__}")
    return float(x)


def finite(x: Any, name: str, *, minimum: float = -math.inf, positive: bool = False) -> float:
    """A finite real number, at least `minimum` (above 0 with `positive`)."""
    v = real(x, name)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {x}")
    if positive and not v > 0:
        raise ValueError(f"{name} must be positive, got {x}")
    if v < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {x}")
    return v


def check_loss(loss_fun: Any) -> str:
    if loss_fun not in ("square_loss", "kl_loss"):
        raise ValueError(
            f"Unknown `loss_fun='{loss_fun}'`. Use one of: {{'square_loss', 'kl_loss'}}."
        )
    return loss_fun


def check_symmetric(symmetric: Any) -> Optional[bool]:
    if symmetric is None or isinstance(symmetric, (bool, np.bool_)):
        return None if symmetric is None else bool(symmetric)
    raise TypeError(f"symmetric must be None, True or False, got {symmetric!r}")


def no_extra(function: str, kwargs: dict) -> None:
    if kwargs:
        names = ", ".join(sorted(kwargs))
        raise NotImplementedError(
            f"{function}: unioma does not support the extra keyword arguments {names} "
            "(POT forwards them to its inner solver)"
        )


def plan_like(plan: np.ndarray, c1: Any) -> np.ndarray:
    """POT returns the plan in C1's dtype (`type_as=C1`)."""
    dt = np.asarray(c1).dtype
    if dt == np.float64:
        return plan
    if dt.kind in "iub":
        warnings.warn(
            "Input structure matrix consists of integers. The transport plan will be "
            "casted accordingly, possibly resulting in a loss of precision. "
            "If this behaviour is unwanted, please make sure your input "
            "structure matrix consists of floating point elements.",
            stacklevel=3,
        )
    return plan.astype(dt)
