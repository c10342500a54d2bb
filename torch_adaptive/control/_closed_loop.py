"""The closed loop: plant + controller + reference + delay, packed into one ODE state (spec §1, §7).

:class:`ClosedLoop` is what the simulator integrates. It owns the state layout: every
:class:`~torch_adaptive.base._state.StatefulModule` in its module tree contributes its declared states,
in module order, to one (B, N) tensor.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from ..base._state import State, StatefulModule
from ..systems._plants import StrictFeedbackPlant
from ._controller import Measurements


class ClosedLoop(nn.Module):
    """Plant (1) under a controller, with the delayed saturated input u(t - tau(t)).

    ``evaluate`` also works on a feature-major (N, B) state (``supports_feature_major``).

    Args:
        plant: a strict-feedback plant with per-plant parameters.
        controller: :class:`~torch_adaptive.control._controller.ObserverDSCController` or
            :class:`~torch_adaptive.control._multi_nussbaum.MultiNussbaumController`.
        reference: t -> (y_r, ydot_r).
        delay: a delay model (``forward(t)`` = tau(t), ``rate(t)`` = taudot(t), ``max_delay``).
        history: u_pre, the input before t = 0.
    """

    supports_feature_major = True
    supports_monitor_signals = True
    supports_step_start = True  # evaluate(t_hold=...): known discontinuities held at the step's start (§7)

    def __init__(self, plant: StrictFeedbackPlant, controller: nn.Module, reference: nn.Module, delay: nn.Module,
                 history: float = 0.0) -> None:
        super().__init__()
        if not math.isfinite(history):
            raise ValueError(f"history (u_pre): expected a finite input before t = 0, got {history!r}")
        self.plant, self.controller, self.reference, self.delay = plant, controller, reference, delay
        self.history = float(history)
        self.batch = plant.batch
        dtype = plant.x.dtype
        # committed time and delay history (a warm start continues both)
        self.register_buffer("clock", torch.zeros((), dtype=dtype))
        self.register_buffer("input_history", torch.empty(self.batch, 0, dtype=dtype))  # (B, L)
        self.register_buffer("input_count", torch.zeros((), dtype=torch.long))
        self.register_buffer("input_dt", torch.full((), float("nan"), dtype=dtype))
        self._layout: list[tuple[StatefulModule, str, int]] = []
        names = set()
        for module in self.modules():
            if isinstance(module, StatefulModule):
                for name, size in module.own_state_layout():
                    if name in names:
                        raise ValueError(f"state name {name!r} declared twice")
                    names.add(name)
                    self._layout.append((module, name, size))
        for module, name, _ in self._layout:
            if getattr(module, name).shape[0] != self.batch:
                raise ValueError(f"controller: state {name!r} has batch size {getattr(module, name).shape[0]}, "
                                 f"expected the plant's batch size {self.batch}")
        self._names = [name for name, _ in self.state_layout()]  # ODE-state order, used at every stage
        self.reset()

    # -------------------------------------------------------------- state packing
    @property
    def compilable(self) -> bool:
        """False if a part cannot go through ``torch.compile`` (``no_dsc``'s nested forward-mode AD)."""
        return all(getattr(module, "compilable", True) for module in self.modules() if module is not self)

    def state_layout(self) -> list[tuple[str, int]]:
        """[(state name, size)] in ODE-state order; the plant's ``x`` comes first."""
        return [("x", self.plant.order)] + [(name, size) for _, name, size in self._layout]

    @property
    def state_size(self) -> int:
        return sum(size for _, size in self.state_layout())

    def pack(self) -> Tensor:
        """The committed states as one ODE state, (B, N)."""
        return torch.cat([self.plant.x] + [getattr(m, name) for m, name, _ in self._layout], dim=1)

    def unpack(self, state: Tensor, feature_major: bool = False, skip=()) -> State:
        """Views of the ODE state by name, each (B, size).

        ``feature_major``: ``state`` is stored (N, B); the views are then transposed slices, so each
        per-plant signal is a contiguous row and compiled loops vectorise along the plants.
        ``skip``: names whose rows ``state`` does not hold (the low-rank states of the fast step).
        """
        out, start = {}, 0
        for name, size in self.state_layout():
            if name in skip:
                continue
            out[name] = state[start:start + size].t() if feature_major else state[:, start:start + size]
            start += size
        return out

    def lowrank_states(self) -> dict[str, tuple]:
        """name -> (regressor, leak (B,), W^0) of the states the fast step may carry in low rank (lowrank.py).

        Collected from the modules' ``lowrank_states()``; none for a system that is not compilable (no_dsc's
        forward-mode AD runs over the state dictionary and needs every state as a tensor).
        """
        if not self.compilable:
            return {}
        out = {}
        for module in self.modules():
            if isinstance(module, StatefulModule):
                out.update(module.lowrank_states())
        return out

    def commit(self, state: Tensor) -> None:
        """Write an ODE state back into the modules' buffers (warm start for the next run)."""
        views = self.unpack(state)
        self.plant.x = views["x"].clone()
        for module, name, _ in self._layout:
            setattr(module, name, views[name].clone())

    def store_input_history(self, queue, clock: float) -> None:
        """Keep the delay queue and the time at the end of a committed run (for a warm start)."""
        self.clock = torch.tensor(clock, dtype=self.clock.dtype)
        self.input_history = queue.samples.clone()
        self.input_count = queue.count.clone()
        self.input_dt = torch.tensor(queue.dt, dtype=self.clock.dtype)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        key = prefix + "input_history"
        if key in state_dict:  # its length depends on dt and the delay: take the saved one's shape
            self.input_history = torch.empty_like(state_dict[key])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def restore_input_history(self, queue) -> None:
        """Refill a fresh queue with the stored history (no-op after build/reset)."""
        if self.input_history.numel() == 0:
            return
        if abs(float(self.input_dt) - queue.dt) > 1e-12 * queue.dt or self.input_history.shape != queue.samples.shape:
            raise ValueError(f"dt: a warm start continues the delay history recorded with dt={float(self.input_dt)}; "
                             f"use the same dt (got {queue.dt}) or call reset() first")
        queue.samples.copy_(self.input_history)
        queue.count.copy_(self.input_count)

    def reset(self) -> None:
        """Initial conditions of §7: every state to its initial value, then the filters omega_i(0).

        Also the clock back to t = 0 and an empty delay history (u = u_pre).
        """
        self.clock = torch.zeros((), dtype=self.clock.dtype)
        self.input_history = torch.empty(self.batch, 0, dtype=self.clock.dtype)
        self.input_count = torch.zeros((), dtype=torch.long)
        self.plant.reset()
        for module, _, _ in self._layout:
            module.reset_state()
        if "delay_integral" in dict(self.state_layout()):
            t0 = torch.zeros((), dtype=self.plant.x.dtype)
            tau0 = self.delay(t0).expand(self.batch)
            self._set_initial("delay_integral", (tau0 * self.history)[:, None])  # I(0) = tau(0) u_pre
        s = self.unpack(self.pack())
        t0 = torch.zeros((), dtype=self.plant.x.dtype)
        m = self._measurements(t0, s, torch.full((self.batch,), self.history, dtype=self.plant.x.dtype))
        initialised = self.controller.initialize(t0, m.y, s, m)
        if "filtered_ctrl" in initialised:
            self._set_initial("filtered_ctrl", initialised["filtered_ctrl"])

    def _set_initial(self, name: str, value: Tensor) -> None:
        for module, state_name, _ in self._layout:
            if state_name == name:
                module.set_initial(name, value)

    # -------------------------------------------------------------- the right-hand side
    def _measurements(self, t: Tensor, s: State, u_delayed: Tensor) -> Measurements:
        x = s["x"]
        return Measurements(t=t, y=self.plant.output(x), u_delayed=u_delayed,
                            taudot=self.delay.rate(t).expand(self.batch), reference=self.reference, x=x)

    def discontinuities(self) -> Tensor | None:
        """(B,) jump times of the plant's piecewise-constant disturbances (None: smooth), spec §7."""
        return self.plant.discontinuities()

    def evaluate(self, t: Tensor, state: Tensor, u_delayed: Tensor, feature_major: bool = False,
                 monitor_signals: bool = True, t_hold: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor]]:
        """(d state / dt, signals) at one stage; pure (writes no buffer).

        ``state`` and the derivative are (B, N), or (N, B) with ``feature_major``. ``t_hold``: the start
        time of the step this stage belongs to, at which piecewise-constant disturbances are evaluated
        (spec §7, known discontinuities); None evaluates them at the stage time.
        ``monitor_signals=False`` (Runge-Kutta stages 2-4, whose signals nobody reads) skips the
        recording-only signals: the true transformed state X, y_ref and the observer error.
        """
        dstate, signals, _ = self._evaluate(t, state, u_delayed, feature_major, monitor_signals, t_hold, {})
        return dstate, signals

    def evaluate_lowrank(self, t: Tensor, state: Tensor, u_delayed: Tensor, lowrank: dict,
                         feature_major: bool = False, monitor_signals: bool = True,
                         t_hold: Tensor | None = None) -> tuple[Tensor, dict[str, Tensor], dict]:
        """:meth:`evaluate` for the fast step (:mod:`torch_adaptive.control._lowrank`): (d state / dt, signals, rates).

        ``lowrank``: name -> LowRankStage for states of :meth:`lowrank_states`; ``state`` holds only the other
        rows (and so does the derivative); ``rates``: name -> LowRankRate, the low-rank form of those states' rates.
        """
        return self._evaluate(t, state, u_delayed, feature_major, monitor_signals, t_hold, lowrank)

    def _evaluate(self, t: Tensor, state: Tensor, u_delayed: Tensor, feature_major: bool, monitor_signals: bool,
                  t_hold: Tensor | None, lowrank: dict) -> tuple[Tensor, dict[str, Tensor], dict]:
        s = self.unpack(state, feature_major, lowrank)
        s.update(lowrank)
        m = self._measurements(t, s, u_delayed)
        derivs, signals = self.controller.evaluate(m, s)
        derivs["x"] = self.plant.rhs(t, s["x"], u_delayed, t_hold)  # (1)
        names = [name for name in self._names if name not in lowrank]
        try:
            if feature_major:
                dstate = torch.cat([derivs[name].t() for name in names], dim=0)
            else:
                dstate = torch.cat([derivs[name] for name in names], dim=1)
        except KeyError as err:
            raise RuntimeError(f"no derivative for state {err.args[0]!r}") from None
        rates = {name: derivs[name] for name in lowrank}
        if monitor_signals:
            signals = self._monitor(t, s, m, signals)
        return dstate, signals, rates

    def _monitor(self, t: Tensor, s: State, m: Measurements, signals: dict[str, Tensor]) -> dict[str, Tensor]:
        """The recording-only signals (X, y_ref, the observer error) added to ``signals``."""
        x_true = self.plant.transformed_state(s["x"])  # X of Remark 1
        x_hat = signals.get("x_hat", x_true)
        y_ref, _ = self.reference(t)
        signals.update(
            t=t.expand(self.batch), y=m.y, y_ref=y_ref.expand(self.batch), x=s["x"], x_hat=x_hat, X=x_true,
            obs_err=(x_true - x_hat).abs().amax(dim=1),
        )
        return signals

    def pushed_signal(self, signals: dict[str, Tensor]) -> Tensor:
        """The value stored in the delay queue at a grid point: the saturated u (spec §13)."""
        return signals["u"]

    def pushed_design_signal(self, signals: dict[str, Tensor]) -> Tensor:
        """The value stored under the order-4 scheme (spec §7 item 1): the designed, unsaturated v."""
        return signals["v"]

    def saturate_input(self, v: Tensor) -> Tensor:
        """sat(v) of the actuator (2), (B,): applied to the history of v after the read (spec §7 item 1)."""
        return self.controller.saturation(v)

    def input_limits(self) -> tuple[Tensor, Tensor]:
        """(u_min, u_max) of the actuator (2), (B,) each: the levels of the saturation events (spec §7 item 2)."""
        return self.controller.saturation.u_min, self.controller.saturation.u_max
