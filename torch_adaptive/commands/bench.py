"""``torch-adaptive bench``: the Speed benchmarks, written to ``<out>/benchmarks.md`` (default ``reports/``).

    torch-adaptive bench [--quick] [--out DIR]

Work-precision diagrams of both examples (error of the reported metrics against a tight reference vs
wall seconds per plant: the library at B = 1024 and B = 1, scipy one plant at a time, the numpy
implementation), the targets of the Speed issue, W2 throughput, memory and the explosion of complexity
(:mod:`torch_adaptive.benchmarks._bench`). ``--quick`` (CI): the same code path on tiny sizes, under 2 minutes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from . import check_output_dir


def register(subparsers) -> None:
    """Add the ``bench`` parser (its description: the first paragraph and what is measured)."""
    title, _, measured = __doc__.split("\n\n")[:3]
    parser = subparsers.add_parser("bench", help="run the speed benchmarks (work-precision of both examples, "
                                                 "targets, W2 throughput, memory, complexity) and write "
                                                 "benchmarks.md/.csv and figures",
                                   description=f"{title}\n\n{measured}",
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("reports"), metavar="DIR",
                        help="output folder, created if needed (default: reports)")
    parser.add_argument("--quick", action="store_true", help="tiny sizes, the same code path (CI, < 2 min)")
    parser.set_defaults(func=run)


def run(args) -> int:
    """Check ``--out`` (a ValueError naming it), run the benchmarks, print the report's path; return 0."""
    check_output_dir(args.out)  # before any work (and before importing torch); creates nothing
    from ..benchmarks._bench import run_benchmarks

    path = run_benchmarks(args.out, quick=args.quick, progress=True)
    print(f"wrote {path}")
    return 0
