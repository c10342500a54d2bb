"""Studies over many plants or designs, each one batched and chunked: population ablations, design
searches, and the sweep machinery they share.

* :mod:`~torch_adaptive.studies.sweep`: chunks of plants on any ``concurrent.futures`` executor,
  written to disk as they finish, resumable after a kill;
* :mod:`~torch_adaptive.studies.population`: random plants around an example's nominal plant;
* :mod:`~torch_adaptive.studies.ablation`: every variant of spec §8 over one population;
* :mod:`~torch_adaptive.studies.tuning`: batched random design search (spec §12);
* :mod:`~torch_adaptive.studies.summary`: statistics and tables (Markdown, CSV, LaTeX);
* :mod:`~torch_adaptive.studies.figures`: matplotlib figures (imported inside the functions).

Nothing here imports torch, matplotlib or dask at import time: the names below are imported from their
modules on first use (PEP 562).
"""

from __future__ import annotations

import importlib

_PUBLIC = {  # name -> the module that defines it
    "AblationPlan": "ablation", "collect_ablation": "ablation", "plan_ablation": "ablation",
    "write_ablation": "ablation", "POPULATIONS": "population", "PopulationSpec": "population",
    "sample_population": "population", "cvar_worst": "summary", "summarize_population": "summary",
    "tuned_comparison": "summary", "wilson_interval": "summary", "mark_not_applicable": "summary",
    "seed_variability": "summary", "ChunkTask": "sweep", "StudyRun": "sweep", "default_run": "sweep",
    "open_executor": "sweep", "run_sweep": "sweep", "SEARCH_SPACE": "tuning", "design_parameters": "tuning",
    "load_tuned": "tuning", "plan_tuning": "tuning", "rank_candidates": "tuning", "write_tuning": "tuning",
    "MarginGrid": "margins", "plan_margins": "margins", "collect_margins": "margins",
    "summarize_cells": "margins", "write_margins": "margins",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
