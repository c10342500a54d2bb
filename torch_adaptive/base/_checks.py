"""Argument checks shared by every layer: batch sizes, dtypes, numbers and per-plant (B,) values.

Each raises a TypeError or ValueError that names the argument as the user wrote it.
"""

from __future__ import annotations

import numbers

import torch
from torch import Tensor

TAU = "tau (input delay)"  # how messages name the delay: the spec's name, as --set and overrides write it


def check_batch_size(batch, name: str = "batch") -> int:
    """B as an ``int``.

    Raises:
        TypeError: naming ``name`` if ``batch`` is not an integer (a bool, a float, a string).
        ValueError: naming ``name`` if ``batch < 1``.
    """
    if isinstance(batch, bool) or not isinstance(batch, numbers.Integral):
        raise TypeError(f"{name}: expected an integer >= 1, got {batch!r} ({type(batch).__name__})")
    if batch < 1:
        raise ValueError(f"{name}: expected an integer >= 1, got {batch!r}")
    return int(batch)


def check_float_dtype(dtype, name: str = "dtype") -> torch.dtype:
    """``dtype`` if it is a floating-point ``torch.dtype`` (states and parameters are real numbers).

    Raises:
        TypeError: naming ``name`` otherwise (an integer or complex dtype, a string).
    """
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"{name}: expected a floating-point torch.dtype (torch.float64 or torch.float32), "
                        f"got {dtype!r}")
    return dtype


def as_numeric(value, dtype: torch.dtype, name: str, expected: str = "a number", device=None) -> Tensor:
    """``torch.as_tensor(value, dtype)``, or a TypeError naming ``name`` if ``value`` is not numeric (a string,
    None, a bool: ``True`` is not a gain)."""
    if value is None or isinstance(value, (str, bytes, bool)) or (
            isinstance(value, Tensor) and value.dtype == torch.bool):
        raise TypeError(f"{name}: expected {expected}, got {value!r} ({type(value).__name__})")
    try:
        return torch.as_tensor(value, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError, OverflowError) as err:  # OverflowError: an int beyond a float
        shown = repr(value) if len(repr(value)) <= 80 else repr(value)[:77] + "..."
        raise TypeError(f"{name}: expected {expected}, got {shown} ({err})") from None


def per_plant(value, batch: int, dtype: torch.dtype, name: str, device=None) -> Tensor:
    """``value``, a number (every plant) or a (B,) tensor or sequence (one a plant), as a finite (B,) tensor.

    Raises:
        TypeError: naming ``name`` if ``value`` is not numeric (a string, None, a bool).
        ValueError: naming ``name`` for a wrong shape or a value that is not finite.
    """
    val = as_numeric(value, dtype, name, f"a number or a ({batch},) tensor", device=device)
    if val.ndim > 1 or (val.ndim == 1 and val.shape[0] not in (1, batch)):
        raise ValueError(f"{name}: expected a scalar or a ({batch},) tensor, got shape {tuple(val.shape)}")
    val = val.expand(batch).clone()
    if not bool(torch.isfinite(val).all()):
        raise ValueError(f"{name}: expected finite values, got {val.tolist()[:8]}")
    return val
