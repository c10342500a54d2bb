"""``torch-adaptive bench``: the Speed benchmarks, written to ``reports/benchmarks.md``."""

from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run the speed benchmarks (W2 scaling, baselines, memory, "
                                                 "complexity, float32) and write benchmarks.md/.csv/.png")
    parser.add_argument("--out", type=Path, default=Path("reports"), help="output folder (default: reports)")
    parser.add_argument("--quick", action="store_true", help="short horizons and small batches (CI)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from ..bench import run_benchmarks

    path = run_benchmarks(args.out, quick=args.quick, progress=True)
    print(f"wrote {path}")
    return 0
