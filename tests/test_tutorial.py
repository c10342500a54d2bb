"""The tutorial docs/your_own_plant.md cannot rot: its script runs end to end (``--quick``), and its plant is
the one the text describes.

* The plant's right-hand side against the equations written out by hand at one state (a second route: the
  numbers below are computed from the formulas, not by the class), and its control coefficients
  (g_1 = 1, g_2 = kt, sign(b): the unknown polarity) through the transformed state of Remark 1.
* ``experiments/your_own_plant.py --quick`` in a fresh process from the repository root (the way a user runs
  it): exit status 0 and every file the tutorial names (check.md, the ranked table and best set of ``tune``,
  the summary of ``ablate``, the figure); the best set of ``tune`` rerun through ``build_example`` gives the
  rms_z1 its ranked table reports (a second route to the same number).
* The tutorial's commands name the script's ``MODULE:ATTR`` and the files it writes.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "your_own_plant.md"


@pytest.fixture
def tutorial_module(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO))
    import experiments.your_own_plant as mod

    return mod


def test_plant_rhs_by_hand(tutorial_module):
    mod = tutorial_module
    params = dict(a=1.1, f=0.4, kt=0.9, r=2.5, kb=0.3, b=-1.5)
    x = torch.tensor([[0.7, -0.2, 0.5]], dtype=torch.float64)
    plant = mod.MotorArm(1, x[0], torch.float64, **params)
    u = torch.tensor([3.0], dtype=torch.float64)
    dx = plant.rhs(torch.tensor(0.0, dtype=torch.float64), x, u)[0].tolist()
    expected = [-0.2,
                -1.1 * math.sin(0.7) - 0.4 * (-0.2) + 0.9 * 0.5,
                -2.5 * 0.5 - 0.3 * (-0.2) + (-1.5) * 3.0]
    assert dx == pytest.approx(expected, rel=1e-15, abs=1e-15)
    # Remark 1: X_1 = x_1, X_2 = x_2 / (g_2 g_3) = x_2 / (kt sign b), X_3 = x_3 / sign(b)
    X = plant.transformed_state(x)[0].tolist()
    assert X == pytest.approx([0.7, -0.2 / (0.9 * -1.0), 0.5 / -1.0], rel=1e-15)
    with pytest.raises(ValueError, match="b: expected != 0"):
        mod.MotorArm(1, x[0], torch.float64, **dict(params, b=0.0))


def test_quick_script_end_to_end(tmp_path):
    out = tmp_path / "tutorial"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               MPLBACKEND="Agg", OMP_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "experiments/your_own_plant.py", "--quick", "--out", str(out)],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert proc.stdout == ""  # --quick is quiet
    for name in ("check/check.md", "tune/proposed/ranked.csv", "tune/proposed/best.toml", "ablate/summary.md",
                 "ablate/per_plant.csv", "motor_arm_tracking.png"):
        assert (out / name).is_file(), name
    assert "Step 1" in (out / "check" / "check.md").read_text()
    # the best set of tune, rerun in this process, gives the rms_z1 of its ranked table
    sys.path.insert(0, str(REPO))
    try:
        import torch_adaptive as ta
        from torch_adaptive.design._config import load_config

        ranked = pd.read_csv(out / "tune" / "proposed" / "ranked.csv")
        best = load_config(out / "tune" / "proposed" / "best.toml")
        spec = ta.resolve_example("experiments.your_own_plant:PLANT")
        run = best["run"]
        r = ta.simulate(ta.build_example(spec, batch=1, overrides=dict(best["parameters"])), run["T"], run["dt"],
                        transient=run["transient"], record_every=None)
        if bool(ranked["bounded"].iloc[0]):
            assert float(r.metrics["rms_z1"][0]) == pytest.approx(float(ranked["rms_z1"].iloc[0]), rel=1e-9)
        per_plant = pd.read_csv(out / "ablate" / "per_plant.csv")
        assert len(per_plant) == 4 and set(per_plant["variant"]) == {"proposed"}
    finally:
        sys.path.remove(str(REPO))


def test_tutorial_names_what_the_script_does():
    text = DOC.read_text()
    for needle in ("experiments.your_own_plant:PLANT", "torch-adaptive check", "torch-adaptive tune",
                   "torch-adaptive ablate", "python experiments/your_own_plant.py --quick"):
        assert needle in text, needle
    assert "your_own_plant.md" in (REPO / "README.md").read_text()
