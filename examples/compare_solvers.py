"""Solve the same data with every backend of a formulation (numpy, CVXPY/Clarabel, SCS,
CasADi/IPOPT, the structured paths) and compare results and solve times.

Run:  python examples/compare_solvers.py [--seeds 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpp_opt import study

SPEC = Path(__file__).resolve().parent.parent / "formulations" / "backends.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    result = study.run_study(study.load_spec(SPEC), seeds=args.seeds)
    print(f"{'column':22s} {'dA1':>12s} {'dB1':>12s} {'dlambda(A_d1)':>14s} {'solve ms':>9s}")
    for row in study.summarize(result):
        m = row["median"]
        print(f"{row['label']:22s} {m['dA']:12.8g} {m['dB']:12.8g} {m['dlambda_Ad']:14.8g} "
              f"{m['solve_ms']:9.3g}")


if __name__ == "__main__":
    main()
