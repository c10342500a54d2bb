"""Studies over many plants or designs, each one batched and chunked: population ablations, design
searches, and the sweep machinery they share.

* :mod:`~torch_adaptive.studies._sweep`: chunks of plants on any ``concurrent.futures`` executor,
  written to disk as they finish, resumable after a kill;
* :mod:`~torch_adaptive.design._population`: random plants around an example's nominal plant;
* :mod:`~torch_adaptive.studies._ablation`: every variant of spec §8 over one population;
* :mod:`~torch_adaptive.studies._tuning`: batched random design search (spec §12);
* :mod:`~torch_adaptive.studies._summary`: statistics and tables (Markdown, CSV, LaTeX);
* :mod:`~torch_adaptive.studies._figures`: matplotlib figures (imported inside the functions);
* :mod:`~torch_adaptive.studies._pipeline`: a study command's setup and step choice, and the writing of a
  finished sweep (``finish_*``); :mod:`~torch_adaptive.studies._reproduce`: the plans and the one sweep of
  ``torch-adaptive reproduce``.

Nothing here imports torch, matplotlib or dask at import time: the names below are imported from their
modules on first use (PEP 562).
"""

from __future__ import annotations

import importlib

_PUBLIC = {  # name -> the module that defines it (relative to torch_adaptive)
    "AblationPlan": "studies._ablation",
    "collect_ablation": "studies._ablation",
    "plan_ablation": "studies._ablation",
    "write_ablation": "studies._ablation",
    "POPULATIONS": "design._population",
    "PopulationSpec": "design._population",
    "sample_population": "design._population",
    "cvar_worst": "studies._summary",
    "summarize_population": "studies._summary",
    "tuned_comparison": "studies._summary",
    "wilson_interval": "studies._summary",
    "mark_not_applicable": "studies._summary",
    "seed_variability": "studies._summary",
    "ChunkTask": "studies._sweep",
    "StudyRun": "studies._sweep",
    "default_run": "studies._sweep",
    "open_executor": "studies._sweep",
    "run_sweep": "studies._sweep",
    "SEARCH_SPACE": "studies._tuning",
    "design_parameters": "studies._tuning",
    "load_tuned": "studies._tuning",
    "plan_tuning": "studies._tuning",
    "rank_candidates": "studies._tuning",
    "write_tuning": "studies._tuning",
    "MarginGrid": "studies._margins",
    "plan_margins": "studies._margins",
    "collect_margins": "studies._margins",
    "summarize_cells": "studies._margins",
    "write_margins": "studies._margins",
}
__all__ = sorted(_PUBLIC)


def __getattr__(name: str):
    """The public name ``name``, imported from its module on first use."""
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f"torch_adaptive.{_PUBLIC[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_PUBLIC))
