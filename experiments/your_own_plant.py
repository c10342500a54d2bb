"""Your own plant, end to end (docs/your_own_plant.md): a DC motor that swings a pendulum arm.

The plant, in the strict-feedback form (1) the controller is made for (angle q = x_1, rate x_2, armature
current x_3, voltage input u delayed by tau):

    x_1' = x_2
    x_2' = -a sin(x_1) - f x_2 + kt x_3                  (gravity, friction, motor torque kt i)
    x_3' = -r x_3 - kb x_2 + b u(t - tau)               (armature: resistance r = R/L, back-emf kb, b = +-1/L)
    y    = x_1

``b``'s sign is the wiring polarity of the motor, unknown to the controller (the population draws it); so
G_3 = b, g_1 = 1, g_2 = kt and the control direction is g' = kt sign(b) (Remark 1). The delay tau is a
per-plant parameter (the population draws it), the voltage saturates at |u| <= u_max.

Import it, or name it on the command line as ``experiments.your_own_plant:PLANT`` from the repository root:

    torch-adaptive check experiments.your_own_plant:PLANT
    torch-adaptive tune experiments.your_own_plant:PLANT --samples 64 --out out/motor_tune
    torch-adaptive ablate experiments.your_own_plant:PLANT --tuned out/motor_tune --plants 64 --out out/motor_ablate

Run this file to do all of it and draw the figure: ``python experiments/your_own_plant.py [--quick] [--out DIR]``
(``--quick``: small sizes, end to end in under two minutes, what tests/test_tutorial.py runs).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import time
from pathlib import Path

import torch
from torch import Tensor, nn

from torch_adaptive import ExampleSpec, PopulationSpec, StrictFeedbackPlant

TEXT = "experiments.your_own_plant:PLANT"  # how every command names it (MODULE:ATTR, from the repository root)


class MotorArm(StrictFeedbackPlant):
    r"""A pendulum arm driven by an armature-controlled DC motor, eq. (1) with n = 3.

    Equation:
        x_1' = x_2
        x_2' = -a sin(x_1) - f x_2 + kt x_3
        x_3' = -r x_3 - kb x_2 + b u(t - tau)
        y    = x_1

    Parameters ((B,) each; nominal): a = m g l / J = 1 (gravity), f = 0.5 (viscous friction / J),
    kt = 0.2 (torque constant / J), r = 2 (R / L), kb = 0.2 (back-emf / L), b = 5 (1 / L, its sign the
    wiring polarity: the unknown control direction).
    """

    order = 3
    parameter_names = ("a", "f", "kt", "r", "kb", "b")
    nominal = dict(a=1.0, f=0.5, kt=0.2, r=2.0, kb=0.2, b=5.0)
    parameter_roles = {
        "a": ("m g l / J", "gravity term"), "f": ("B / J", "viscous friction"),
        "kt": ("K_t / J", "torque constant: g_2 of (1)"), "r": ("R / L", "armature resistance"),
        "kb": ("K_b / L", "back-emf constant"), "b": ("+-1 / L", "input gain G_3; its sign is the wiring polarity"),
    }
    parameter_bounds = {
        "kt": ("!= 0", "the torque constant g_2 of (1)"),
        "b": ("!= 0", "the input gain G_3 = b must not vanish"),
    }

    def rhs(self, t: Tensor, x: Tensor, u_delayed: Tensor, t_hold: Tensor | None = None) -> Tensor:
        x1, x2, x3 = x[:, 0], x[:, 1], x[:, 2]  # (B,) each
        dx1 = x2  # (1), g_1 = 1
        dx2 = -self.a * torch.sin(x1) - self.f * x2 + self.kt * x3  # (1), g_2 = kt
        dx3 = -self.r * x3 - self.kb * x2 + self.b * u_delayed  # (1), G_3 = b
        return torch.stack([dx1, dx2, dx3], dim=1)  # (B, 3)

    def ctrl_coeffs(self) -> Tensor:
        """(B, 3): g_1 = 1, g_2 = kt, g_3 = sign(G_3) = sign(b) (Remark 1)."""
        return torch.stack([torch.ones_like(self.b), self.kt, torch.sign(self.b)], dim=1)


class ArmReference(nn.Module):
    """y_r = 0.5 sin(0.5 t) rad, ydot_r = 0.25 cos(0.5 t)."""

    def forward(self, t: Tensor) -> tuple[Tensor, Tensor]:
        return 0.5 * torch.sin(0.5 * t), 0.25 * torch.cos(0.5 * t)


# The controller's parameters (spec names; docs/method.md). Observer gains: the gain `check` proposes for
# inequality (76) (design step 2; the first try, (s + 6)^3 = k (18, 108, 216), fails it); a 4-node grid on
# [-2, 2] for every network input, 2 nodes an axis for the W_S network (2^5 = 32 nodes); the rest is the set
# the search for the built-in order-3 chain found (torch_adaptive.design._examples.CHAIN_BEST_FOUND[3]), a first
# guess that tune then improves.
PARAMS = dict(
    k_1=8.931, k_2=43.86, k_3=35.63,
    lo=-2.0, hi=2.0, width=2.0, nodes=4, nodes_S=2,
    K=6.441, K_2=2.0, C_1=0.969, C_2=0.2839, C_3=0.426, pi_2=0.1798, pi_3=0.07822,
    sigma=0.1955, sigma_s1=None, gamma_s1=0.6348, gamma_1=0.01423, gamma_2=0.01571, gamma_3=0.06139,
    gamma_S=0.006243, gamma_H=0.1171, beta=0.5564, vartheta=1.528,
    W0=0.08, W_s1_0=0.1, W_1_0=0.13, W_f_0=0.13, W_S_0=0.0, W_H_0=0.4532, zeta0=0.0,
    tau=0.05, u_min=-10.0, u_max=10.0, u_pre=0.0,
    x0_1=0.2, x0_2=0.0, x0_3=0.0, xhat0_1=0.0, xhat0_2=0.0, xhat0_3=0.0,
)

PLANT = ExampleSpec(
    name="motor_arm", order=3, plant=MotorArm, plant_params=dict(MotorArm.nominal), reference=ArmReference,
    params=PARAMS, t_end=10.0, dt=5e-3, transient=2.0, time_label="t (s)",
    description="DC motor and pendulum arm, n = 3, unknown polarity sign(b), tau = 0.05 s, |u| <= 10 V",
    # the population of ablate / margins: every constant +-20 %, the polarity drawn, the start angle
    # 0.2 + U(-0.2, 0.2) rad, tau = 0.05 U(0.5, 1.5) s
    population=PopulationSpec(scaled=("a", "f", "kt", "r", "kb", "b"), signed=("b",),
                              initial_offset={"x0_1": 0.2}),
    # the log-uniform ranges of tune (spec names)
    tuning_ranges={"K": (0.2, 50.0), "C_1": (0.05, 10.0), "C_2": (0.05, 10.0), "C_3": (0.05, 10.0),
                   "pi_2": (0.005, 0.5), "pi_3": (0.005, 0.5), "sigma": (0.01, 10.0), "gamma_s1": (0.002, 2.0),
                   "gamma_1": (0.002, 2.0), "gamma_2": (0.002, 2.0), "gamma_3": (0.002, 2.0),
                   "gamma_S": (0.001, 1.0), "gamma_H": (0.001, 1.0), "beta": (0.2, 10.0), "vartheta": (0.1, 10.0)},
    margin_grid=("0.5:4:4", "5:40:4"),
)


def _cli(*argv: str, quiet: bool = False) -> str:
    """Run ``torch-adaptive ARGV`` in this process (what the shell command does); its printed output."""
    from torch_adaptive.cli import main

    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
        status = main(list(argv))
    text = buffer.getvalue()
    if not quiet:
        print(f"$ torch-adaptive {' '.join(argv)}\n{text}")
    if status != 0:
        raise RuntimeError(f"torch-adaptive {' '.join(argv)} exited {status}:\n{text}")
    return text


def figure(out: Path, t_end: float, dt: float, tuned: Path | None = None) -> Path:
    """y vs y_r, z_1 and u of the nominal plant with the example's set and with tune's best set."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import torch_adaptive as ta
    from torch_adaptive.design._config import load_config

    spec = ta.resolve_example(TEXT)
    runs = {"defaults": {}}
    if tuned is not None and (tuned / "proposed" / "best.toml").exists():
        runs["tuned"] = dict(load_config(tuned / "proposed" / "best.toml").get("parameters", {}))
    fig, axes = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for label, over in runs.items():
        loop = ta.build_example(spec, batch=1, overrides=over)
        r = ta.simulate(loop, t_end, dt, transient=min(spec.transient, t_end / 2), record_every=max(dt, 0.02))
        t = r.t.numpy()
        axes[0].plot(t, r.series["y"][:, 0].numpy(), label=f"y ({label})")
        axes[1].plot(t, r.series["z1"][:, 0].numpy(), label=label)
        axes[2].plot(t, r.series["u"][:, 0].numpy(), label=label)
    axes[0].plot(t, r.series["y_ref"][:, 0].numpy(), "k--", label="y_r")
    axes[0].set_ylabel("angle y (rad)")
    axes[1].set_ylabel("z_1 = y - y_r")
    axes[2].set_ylabel("u = sat(v) (V)")
    axes[2].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("motor_arm, nominal plant: proposed design")
    fig.tight_layout()
    path = out / "motor_arm_tracking.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="small sizes (under two minutes), quiet")
    parser.add_argument("--out", default="out/your_own_plant", help="output folder (default out/your_own_plant)")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    quiet = args.quick
    start = time.perf_counter()
    if args.quick:  # sizes: a short horizon at a fixed step, a handful of candidates and plants, in this process
        # (--executor serial: starting a pool of worker processes cost ~2/3 of a quick run; a user's MODULE:ATTR in
        # a worker process is tests/test_plugins.py's check)
        run, samples, plants, variants = (["--T", "1", "--dt", "5e-3", "--transient", "0.5", "--executor", "serial"],
                                          "4", "4", ["proposed"])
    else:
        run, samples, plants, variants = ["--dt", "5e-3"], "64", "64", ["proposed", "no_lambda", "no_delay_comp"]
    report = _cli("check", TEXT, "--out", str(out / "check"), quiet=quiet)
    _cli("tune", TEXT, "--samples", samples, *run, "--out", str(out / "tune"), "--overwrite", quiet=quiet)
    _cli("ablate", TEXT, "--variants", *variants, "--tuned", str(out / "tune"), "--plants", plants, *run,
         "--out", str(out / "ablate"), "--overwrite", quiet=quiet)
    path = figure(out, 1.0 if args.quick else 10.0, 5e-3, tuned=out / "tune")
    if not quiet:
        print(f"figure: {path}  ({time.perf_counter() - start:.0f} s in all)")
    return 0 if "Summary:" in report else 1


if __name__ == "__main__":
    sys.exit(main())
