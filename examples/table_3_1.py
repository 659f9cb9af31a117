"""Reproduce Table 3.1 from simulated data of the nonlinear 3D robot (the README's main job
through the Python API; ``ddpp compare formulations/table-3-1.toml`` does the same).

Run:  python examples/table_3_1.py [--seeds 20] [--workers 2]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from ddpp_opt import study

SPEC = Path(__file__).resolve().parent.parent / "formulations" / "table-3-1.toml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()
    spec = study.load_spec(SPEC)
    result = study.run_study(spec, seeds=args.seeds, workers=args.workers)
    print(study.markdown_table(result))
    print(f"{args.seeds} seeds in {result.wall_s:.1f} s")


if __name__ == "__main__":
    main()
