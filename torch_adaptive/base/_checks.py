"""Argument checks shared by every layer: batch sizes, dtypes, numbers and per-plant (B,) values.

Each raises a TypeError or ValueError that names the argument as the user wrote it.
"""

from __future__ import annotations

import math
import numbers

import torch
from torch import Tensor

FLOAT_DTYPES = (torch.float64, torch.float32)  # the dtypes states and parameters may have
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
    if not isinstance(dtype, torch.dtype) or dtype not in FLOAT_DTYPES:  # bfloat16/float16: no float64 casts
        raise TypeError(f"{name}: expected a floating-point torch.dtype, torch.float64 or torch.float32 (half "
                        f"precisions are not supported), got {dtype!r}")
    return dtype


def is_complex(value) -> bool:
    """Whether ``value`` holds complex numbers (a Python or numpy complex, a complex tensor or array): a real
    parameter would silently lose their imaginary part in a cast."""
    if isinstance(value, complex):
        return True
    if isinstance(value, Tensor):
        return value.is_complex()
    kind = getattr(getattr(value, "dtype", None), "kind", None)  # numpy arrays and scalars
    return kind == "c"


def check_transient(transient, t_end: float, name: str = "transient") -> float:
    """T_tr of the metrics (spec §9) as a float, checked against the horizon T: a finite number with
    0 <= T_tr < T (at T_tr >= T no sample lies after the transient and every metric after it is NaN). One rule
    for the API (:func:`~torch_adaptive.sim._simulate.simulate`, the studies' runs) and the command line.

    Raises:
        ValueError: naming ``name`` (e.g. ``"--transient"``, ``"[run] transient"``).
    """
    if isinstance(transient, bool) or not isinstance(transient, numbers.Real) or not (
            math.isfinite(transient) and transient >= 0):
        raise ValueError(f"{name}: expected a finite T_tr >= 0, got {transient!r}")
    if not transient < t_end:
        raise ValueError(f"{name} {float(transient):g}: expected a transient T_tr < T = {float(t_end):g} (no sample "
                         "after the transient: every metric after it would be NaN)")
    return float(transient)


def as_numeric(value, dtype: torch.dtype, name: str, expected: str = "a number", device=None) -> Tensor:
    """``torch.as_tensor(value, dtype)``, or a TypeError naming ``name`` if ``value`` is not numeric (a string,
    None, a bool: ``True`` is not a gain)."""
    if value is None or isinstance(value, (str, bytes, bool)) or (
            isinstance(value, Tensor) and value.dtype == torch.bool):
        raise TypeError(f"{name}: expected {expected}, got {value!r} ({type(value).__name__})")
    if is_complex(value):
        raise TypeError(f"{name}: expected {expected} (real), got a complex value {value!r}")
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
