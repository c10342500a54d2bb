"""Floor 4: the batched simulator: fixed-grid Runge-Kutta on torchdiffeq or a fused loop, the delay history,
online metrics, results, and process-parallel runs.

The modules, in the order a run meets them (docs/method.md, "Integration"):

* ``_simulate``: ``simulate()``: argument checks, the grid, the path (torchdiffeq, fused eager, compiled), the
  loop around the step, the final grid point, the result;
* ``_step``: one fused step of the ``linear_u`` scheme as a pure function, ``step(k, t_start, windows, carry) ->
  (carry, signals)``, with the low-rank networks as a carry transform (its *frame*) of the same step;
* ``_carry``: :class:`~._carry.StepCarry`, what a step carries (state, queue, count, active, t_div, metrics);
* ``_tableau``: the Runge-Kutta methods as data (stages, weights, order);
* ``_history``: the delay queue (a tensor ring buffer) and its reads, linear in u or cubic in v;
* ``_order4``, ``_events``: the order-4 scheme (``history="cubic_v"``, spec §7) and its event location;
* ``_metrics``: the online metrics of spec §9 (grid sums, windows, divergence times);
* ``_budget``: memory and time estimates checked before a run starts;
* ``_precompiled``: the compiled step kept across processes (``torch.compile(...).aot_compile``);
* ``_parallel``: a batch split across worker processes; ``_results``: :class:`SimResult`.

Internal: the public names are re-exported by :mod:`torch_adaptive`.
"""
