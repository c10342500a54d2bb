"""Simulation results: recorded series (time first, (T, B, ...)), per-plant metrics and status."""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field

from torch import Tensor


@dataclass
class SimResult:
    """What :func:`~torch_adaptive.sim._simulate.simulate` returns.

    Attributes:
        t: recorded times, (T,).
        series: signal name -> (T, B) or (T, B, n) tensor (stage-1 values at recorded grid points).
        metrics: metric name -> (B,) tensor (spec §9; see :mod:`torch_adaptive.sim._metrics`).
        bounded: (B,) bool, never flagged diverged. t_div: (B,) divergence time (NaN if bounded).
        final_state: the packed ODE state at t = T, (B, N).
        info: run settings (dt, method, path, wall time, ...).
    """

    t: Tensor
    series: dict[str, Tensor]
    metrics: dict[str, Tensor]
    bounded: Tensor
    t_div: Tensor
    final_state: Tensor
    info: dict = field(default_factory=dict)

    @property
    def batch(self) -> int:
        return self.bounded.shape[0]

    def __getitem__(self, name: str) -> Tensor:
        return self.series[name]

    def to_frame(self, plant: int | None = 0):
        """Recorded series as a pandas DataFrame.

        ``plant=b``: one row per recorded time with columns ``t``, each scalar signal, and
        ``x1..xn``, ``xhat1..xhatn`` for vector signals. ``plant=None``: long format with a
        ``plant`` column, every plant stacked.

        Raises:
            ValueError: naming ``plant``, for anything but None or an integer in 0..B-1.
        """
        import pandas as pd

        if plant is not None and (isinstance(plant, bool) or not isinstance(plant, numbers.Integral)
                                  or not 0 <= plant < self.batch):
            raise ValueError(f"plant: expected None or an integer in 0..{self.batch - 1} (B = {self.batch}), "
                             f"got {plant!r}")
        plants = range(self.batch) if plant is None else [int(plant)]
        frames = []
        for b in plants:
            cols = {"t": self.t.cpu().numpy()}
            for name, values in self.series.items():
                if values.ndim == 2:
                    cols[name] = values[:, b].cpu().numpy()
                else:
                    label = {"x_hat": "xhat"}.get(name, name)
                    for j in range(values.shape[2]):
                        cols[f"{label}{j + 1}"] = values[:, b, j].cpu().numpy()
            frame = pd.DataFrame(cols)
            if plant is None:
                frame.insert(0, "plant", b)
            frames.append(frame)
        return frames[0] if plant is not None else pd.concat(frames, ignore_index=True)

    def metrics_frame(self):
        """Per-plant metrics as a DataFrame, one row a plant (column ``plant`` first)."""
        import pandas as pd

        cols = {"plant": list(range(self.batch))}
        for name, values in self.metrics.items():
            cols[name] = values.cpu().numpy()
        frame = pd.DataFrame(cols)
        frame["bounded"] = frame["bounded"].astype(bool)
        return frame
