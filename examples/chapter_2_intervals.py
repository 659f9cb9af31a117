"""Chapter 2: identify the 2D robot from N = 10 samples starting at i = 10, 50, 90 (and the
sweep of Fig. 2.6); the model errors and the gain error fall as the data approach equilibrium.

Run:  python examples/chapter_2_intervals.py [--seeds 3]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpp_opt import study

SPEC = Path(__file__).resolve().parent.parent / "formulations" / "chapter-2-intervals.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    result = study.run_study(study.load_spec(SPEC), seeds=args.seeds)
    print(f"{'column':14s} {'i':>4s} {'||F_i-F_0||/||F_0||':>20s} {'||A_i-A_0||':>12s} "
          f"{'||B_i-B_0||':>12s} {'max ||x||':>10s}")
    for row in study.summarize(result):
        if row["sweep"] in (10, 50, 90):
            m = row["median"]
            print(f"{row['label']:14s} {row['sweep']:4d} {m['dF']:20.3g} {m['dA']:12.4g} "
                  f"{m['dB']:12.4g} {m['x_max']:10.3g}")


if __name__ == "__main__":
    main()
