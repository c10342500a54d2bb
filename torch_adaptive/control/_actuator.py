"""Actuator saturation, eq. (2) as resolved by spec R2: u = sat(v) = min(max(v, u_min), u_max)."""

from __future__ import annotations

import torch
from torch import Tensor

from ..base._checks import check_batch_size, check_float_dtype


def saturate(v: Tensor, u_min: Tensor, u_max: Tensor) -> Tensor:
    """sat(v) = min(max(v, u_min), u_max), eq. (2)/R2. v: (B,); limits: (B,) or scalars."""
    return torch.minimum(torch.maximum(v, u_min), u_max)


def as_limits(u_min, u_max, batch: int, dtype: torch.dtype, device=None) -> tuple[Tensor, Tensor]:
    """Check and broadcast saturation limits to (B,) tensors.

    Raises:
        TypeError: if a limit is not numeric (a string, None, a bool), or ``batch`` / ``dtype`` is not valid.
        ValueError: if a limit is NaN, has the wrong shape, or u_min >= u_max anywhere.
    """
    batch = check_batch_size(batch)
    check_float_dtype(dtype)
    for name, value in (("u_min", u_min), ("u_max", u_max)):
        if value is None or isinstance(value, (str, bytes, bool)):
            raise TypeError(f"{name}: expected a number or a ({batch},) tensor, got {value!r} "
                            f"({type(value).__name__})")
    lo = torch.as_tensor(u_min, dtype=dtype, device=device)
    hi = torch.as_tensor(u_max, dtype=dtype, device=device)
    for name, val in (("u_min", lo), ("u_max", hi)):
        if val.ndim > 1 or (val.ndim == 1 and val.shape[0] not in (1, batch)):
            raise ValueError(f"{name}: expected a scalar or a ({batch},) tensor, got shape {tuple(val.shape)}")
        if torch.isnan(val).any():
            raise ValueError(f"{name}: expected a number, got NaN")
    lo, hi = lo.expand(batch).clone(), hi.expand(batch).clone()
    if not bool((lo < hi).all()):
        raise ValueError(f"u_min, u_max: expected u_min < u_max for every plant, got u_min={lo.tolist()[:4]}, "
                         f"u_max={hi.tolist()[:4]}")
    return lo, hi


class Saturation(torch.nn.Module):
    """The actuator u = sat(v), eq. (2)/R2, with per-plant limits as (B,) buffers."""

    def __init__(self, u_min, u_max, batch: int, dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        lo, hi = as_limits(u_min, u_max, batch, dtype)
        self.register_buffer("u_min", lo)  # (B,)
        self.register_buffer("u_max", hi)  # (B,)

    def forward(self, v: Tensor) -> Tensor:
        return saturate(v, self.u_min, self.u_max)
