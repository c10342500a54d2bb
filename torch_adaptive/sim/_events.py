"""Event times inside a step of the order-4 scheme (spec §7 item 2), per plant, as tensors.

A plant's right-hand side kinks where v(t) crosses u_min or u_max (the current u in the lambda system and the
compensator), where the delayed argument crosses them (vtilde(t - tau(t)) = bound) and jumps where
t - tau(t) = 0 (the history's known discontinuity). :func:`step_events` returns, per plant, the sorted
distinct event times strictly inside (t_k, t_{k+1}); the step is then split there, each plant at its own
times (``_order4``). Roots of the cubics are bracketed on their monotone pieces and bisected.
"""

from __future__ import annotations

import torch
from torch import Tensor

EVENT_TOLERANCE = 1e-9  # relative to dt: events closer than this to a step end or to each other are merged
BISECTIONS = 48  # halvings of a bracket of width <= 3 (unit node spacing): 3 * 2^-48 ~ 1e-14


def newton_coefficients(f0: Tensor, f1: Tensor, f2: Tensor, f3: Tensor, nodes) -> tuple[Tensor, ...]:
    """Monomial coefficients (c0..c3) in w of the interpolant through values at w = 0, 1, 2, 3, truncated to
    degree ``nodes`` - 1 (Newton's forward differences; ``nodes`` an int or a 0-d tensor)."""
    zero = torch.zeros_like(f0)
    d1 = torch.where(torch.as_tensor(nodes > 1), f1 - f0, zero)
    d2 = torch.where(torch.as_tensor(nodes > 2), f2 - 2.0 * f1 + f0, zero)
    d3 = torch.where(torch.as_tensor(nodes > 3), f3 - 3.0 * f2 + 3.0 * f1 - f0, zero)
    # f0 + d1 w + d2 w (w - 1) / 2 + d3 w (w - 1)(w - 2) / 6 in powers of w
    return f0, d1 - 0.5 * d2 + d3 / 3.0, 0.5 * (d2 - d3), d3 / 6.0


def cubic(c: tuple[Tensor, ...], w: Tensor) -> Tensor:
    return ((c[3] * w + c[2]) * w + c[1]) * w + c[0]


def _stationary_points(c: tuple[Tensor, ...], lo: Tensor, hi: Tensor) -> tuple[Tensor, Tensor]:
    """The stationary points of the cubic inside (lo, hi), ascending, NaN where none (2 x (B,))."""
    a, b, cc = 3.0 * c[3], 2.0 * c[2], c[1]
    nan = torch.full_like(a, float("nan"))
    disc = b * b - 4.0 * a * cc
    root = torch.sqrt(torch.where(disc >= 0, disc, nan))
    q = -0.5 * (b + torch.copysign(root, b))  # the stable quadratic formula
    r1 = torch.where(a != 0, q / torch.where(a != 0, a, 1.0), torch.where(b != 0, -cc / torch.where(b != 0, b, 1.0),
                                                                        nan))
    r2 = torch.where((a != 0) & (q != 0), cc / torch.where(q != 0, q, 1.0), nan)
    r1 = torch.where((r1 > lo) & (r1 < hi), r1, nan)
    r2 = torch.where((r2 > lo) & (r2 < hi), r2, nan)
    first = torch.where(torch.isnan(r1) | (r2 < r1), r2, r1)
    second = torch.where(torch.isnan(r1) | (r2 < r1), r1, r2)
    return first, second


def cubic_roots(c: tuple[Tensor, ...], lo: Tensor, hi: Tensor, level: Tensor) -> list[Tensor]:
    """The (up to 3) roots of P(w) = level in (lo, hi) per plant: 3 x (B,), NaN where none.

    Each monotone piece between stationary points with a sign change is bisected (:data:`BISECTIONS`).
    """
    nan = torch.full_like(lo, float("nan"))
    r1, r2 = _stationary_points(c, lo, hi)
    points = [lo, torch.where(torch.isnan(r1), hi, r1), torch.where(torch.isnan(r2), hi, r2), hi]
    left = torch.stack(points[:3])  # (3, B) the pieces
    right = torch.stack(points[1:])
    coefficients = tuple(x.expand_as(left) for x in c)
    g_left = cubic(coefficients, left) - level
    bracket = (g_left * (cubic(coefficients, right) - level) < 0) & (right > left)
    if not bool(bracket.any()):
        return [nan, nan, nan]
    for _ in range(BISECTIONS):
        middle = 0.5 * (left + right)
        g_middle = cubic(coefficients, middle) - level
        same = g_middle * g_left > 0
        left = torch.where(same, middle, left)
        g_left = torch.where(same, g_middle, g_left)
        right = torch.where(same, right, middle)
    roots = torch.where(bracket, 0.5 * (left + right), torch.full_like(left, float("nan")))
    return list(roots.unbind(0))


def merge_events(candidates: Tensor, t0: Tensor, t1: Tensor, dt) -> Tensor:
    """(B, E) candidate times (NaN: none) -> (B, E) sorted distinct events strictly inside (t0, t1), NaN-padded
    at the end (events within EVENT_TOLERANCE dt of an end or of each other are merged)."""
    tol = EVENT_TOLERANCE * dt
    nan = torch.full_like(candidates, float("nan"))
    inside = (candidates > t0 + tol) & (candidates < t1 - tol)
    events, _ = torch.sort(torch.where(inside, candidates, nan), dim=1)  # NaN sorts last
    previous = torch.cat([torch.full_like(events[:, :1], float("-inf")), events[:, :-1]], dim=1)
    events = torch.where(events - previous > tol, events, nan)
    events, _ = torch.sort(events, dim=1)
    return events


def merge_tagged(candidates: Tensor, tags: Tensor, t0: Tensor, t1: Tensor, dt, keep: Tensor | None = None):
    """:func:`merge_events` that carries a tag per candidate ((B, E), 0: no crossing of v, 1 / 2: a crossing of
    v at u_min / u_max); a merged pair keeps the crossing's tag. ``keep`` (B,) bool: plants whose events count
    (others: none). Returns (events, tags), (B, E) each, sorted, NaN-padded at the end."""
    tol = EVENT_TOLERANCE * dt
    nan = torch.full_like(candidates, float("nan"))
    inside = (candidates > t0 + tol) & (candidates < t1 - tol)
    if keep is not None:
        inside = inside & keep[:, None]
    events, order = torch.sort(torch.where(inside, candidates, nan), dim=1, stable=True)  # NaN sorts last
    tags = torch.gather(tags, 1, order)
    dup = (events[:, 1:] - events[:, :-1]) <= tol  # (B, E - 1); NaN compares False
    head = torch.where(dup & (tags[:, :-1] == 0), tags[:, 1:], tags[:, :-1])
    tags = torch.cat([head, tags[:, -1:]], dim=1)
    tags = torch.cat([tags[:, :1], torch.where(dup, torch.zeros_like(tags[:, 1:]), tags[:, 1:])], dim=1)
    events = torch.cat([events[:, :1], torch.where(dup, nan[:, 1:], events[:, 1:])], dim=1)
    events, order = torch.sort(events, dim=1, stable=True)
    return events, torch.gather(tags, 1, order)
