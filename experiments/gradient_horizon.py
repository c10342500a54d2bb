"""Example 1: how the gradient of the tracking error with respect to the design grows with the horizon.

``simulate(..., grad=True)`` differentiates a run through the whole closed loop (docs/gradients.md). Example 1
(eq. (89), y_r = cos t, tau = 0.35 s, |u| <= 10) with the paper's design is not a tracking loop (docs/method.md,
Findings): the outer loop goes unstable, the Nussbaum argument wanders and the trajectory is chaotic, so the
sensitivity of rms_z1 to a design gain may grow with the horizon T until gradient descent on long horizons
follows noise. This script measures it: for each horizon T it runs the nominal plant (B = 1) with
the library's parameters (``get_example("example1").defaults()``; change one through ``overrides``), takes

    g(T) = d rms_z1(T) / d theta,  theta = (C_1, K, sigma, gamma_S)

by autograd, rms_z1(T) = sqrt((1/T) int_0^T z_1^2 dt) (the metric of spec §9 with T_tr = 0: the window starts at
0 so that short horizons have one), and writes |g(T)| for each gain and the Euclidean norm. The step is
dt = 0.01 s by default (the derivative of the discrete map at that step; Example 1's studies run at 5e-3, where
a run costs twice as much). Long runs are checkpointed (``checkpoint=``, the tape of 200 steps at a time).

Run headless::

    python experiments/gradient_horizon.py --out reports/tuning [--T 0.5,1,2,3,5,10] [--dt 0.01] [--quick]

Measured (2026-12-18, dt = 0.01, the default horizons; reports/tuning/example1_grad_horizon.csv): |grad| grows by
five orders of magnitude over the first 3 s (4e-5 at T = 0.5 s, 2e-3 at 1 s, 0.06 at 2 s, 0.37 at 3 s: the
0.35 s dead time, then the loop's growth), then levels off (1.7 at 5 s, 2.2 at 10 s) while the signs of
d/dC_1, d/dK and d/dsigma flip between T = 5 and 10 s: the gradient of a long run says little about the
direction that helps at another horizon.

Output in --out: example1_grad_horizon.csv (one row a horizon: T, steps, rms_z1, the four derivatives, the
norm, the wall time of forward + backward) and example1_grad_horizon.png (|g| against T, log scale).
``--quick``: T = 0.5, 1, 2 at dt = 0.01 (about two minutes on a loaded 2-core machine; the default list about
fifteen).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import torch

from torch_adaptive.design._examples import build_example, get_example
from torch_adaptive.sim._simulate import simulate

overrides: dict = {}  # spec name -> value, e.g. a different tau or actuator limit (empty: the paper's values)
GAINS = ("C_1", "K", "sigma", "gamma_S")  # the design parameters differentiated
CHECKPOINT = 200  # steps of tape kept at a time on runs longer than twice this


def gradient_at(t_end: float, dt: float) -> dict:
    """rms_z1 over [0, T] and its derivatives with respect to :data:`GAINS`, one nominal plant."""
    defaults = get_example("example1").defaults()
    theta = {name: torch.tensor(float(overrides.get(name, defaults[name])), dtype=torch.float64,
                                requires_grad=True) for name in GAINS}
    loop = build_example("example1", "proposed", 1, overrides={**overrides, **theta})
    steps = round(t_end / dt)
    started = time.perf_counter()
    result = simulate(loop, t_end, dt, grad=True, progress=False, record_every=None,
                      checkpoint=CHECKPOINT if steps > 2 * CHECKPOINT else None)
    rms = result.metrics["rms_z1"][0]
    grads = torch.autograd.grad(rms, list(theta.values()))
    row = dict(T=t_end, dt=dt, steps=steps, rms_z1=float(rms.detach()), bounded=bool(result.bounded[0]))
    row.update({f"d_{name}": float(g) for name, g in zip(GAINS, grads)})
    row["grad_norm"] = math.sqrt(sum(float(g) ** 2 for g in grads))
    row["wall_s"] = time.perf_counter() - started
    return row


def write_plot(frame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for name in GAINS:
        ax.semilogy(frame["T"], frame[f"d_{name}"].abs(), "o-", label=f"|d rms_z1 / d {name}|")
    ax.semilogy(frame["T"], frame["grad_norm"], "k.-", lw=2, label="|grad| (the four)")
    ax.set_xlabel("horizon T (s)")
    ax.set_ylabel("gradient magnitude")
    ax.set_title("Example 1 (proposed): d rms_z1(T) / d theta against T", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    import pandas as pd

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("reports/tuning"))
    parser.add_argument("--T", default="0.5,1,2,3,5,10", help="horizons, comma-separated (s)")
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--quick", action="store_true", help="T = 0.5, 1, 2 at dt = 0.01")
    args = parser.parse_args(argv)
    horizons = [0.5, 1.0, 2.0] if args.quick else [float(v) for v in args.T.split(",")]
    dt = 0.01 if args.quick else args.dt
    torch.set_num_threads(1)
    rows = []
    for t_end in horizons:
        row = gradient_at(t_end, dt)
        rows.append(row)
        print(f"T = {t_end:5.2f} s ({row['steps']} steps): rms_z1 = {row['rms_z1']:.4g}, "
              f"|grad| = {row['grad_norm']:.4g}  ({row['wall_s']:.1f} s)", flush=True)
    frame = pd.DataFrame(rows)
    args.out.mkdir(parents=True, exist_ok=True)
    frame.to_csv(args.out / "example1_grad_horizon.csv", index=False, float_format="%.4g")
    write_plot(frame, args.out / "example1_grad_horizon.png")
    print(f"wrote {args.out / 'example1_grad_horizon.csv'} and {args.out / 'example1_grad_horizon.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
