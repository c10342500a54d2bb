"""Studies over many plants or designs, each one batched and chunked: population ablations, design
searches, and the sweep machinery they share.

* :mod:`~torch_adaptive.studies.sweep`: chunks of plants on any ``concurrent.futures`` executor,
  written to disk as they finish, resumable after a kill;
* :mod:`~torch_adaptive.studies.population`: random plants around an example's nominal plant;
* :mod:`~torch_adaptive.studies.ablation`: every variant of spec §8 over one population;
* :mod:`~torch_adaptive.studies.tuning`: batched random design search (spec §12);
* :mod:`~torch_adaptive.studies.summary`: statistics and tables (Markdown, CSV, LaTeX);
* :mod:`~torch_adaptive.studies.figures`: matplotlib figures (imported inside the functions).

Nothing here imports matplotlib or dask at import time.
"""

from .ablation import AblationPlan, collect_ablation, plan_ablation, write_ablation
from .population import POPULATIONS, PopulationSpec, sample_population
from .summary import cvar_worst, summarize_population, tuned_comparison
from .sweep import ChunkTask, StudyRun, default_run, open_executor, run_sweep
from .tuning import SEARCH_SPACE, design_parameters, load_tuned, plan_tuning, rank_candidates, write_tuning

__all__ = [
    "AblationPlan", "ChunkTask", "POPULATIONS", "PopulationSpec", "SEARCH_SPACE", "StudyRun", "collect_ablation",
    "cvar_worst", "default_run", "design_parameters", "load_tuned", "open_executor", "plan_ablation",
    "plan_tuning", "rank_candidates", "run_sweep", "sample_population", "summarize_population",
    "tuned_comparison", "write_ablation", "write_tuning",
]
