"""Wall time of ``ddpp compare formulations/table-3-1.toml --seeds 100`` with 1 and 2 workers
(issue 5: at most 60 s with 2 workers on 2 cores), measured side by side in one run.

Run:  python benchmarks/bench_compare.py [--seeds 100]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SPEC = Path(__file__).resolve().parent.parent / "formulations" / "table-3-1.toml"


def wall(seeds: int, workers: int) -> float:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "compare", str(SPEC), "--seeds",
                        str(seeds), "--workers", str(workers), "--out", out, "--json"],
                       check=True, capture_output=True)
        return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100)
    seeds = ap.parse_args().seeds
    times = {w: wall(seeds, w) for w in (1, 2)}
    print(f"| workers | wall s (table-3-1, {seeds} seeds, incl. start-up and figures) |")
    print("|---|---|")
    for w, t in times.items():
        print(f"| {w} | {t:.1f} |")
    print(f"\nspeed-up with 2 workers: {times[1] / times[2]:.2f}x")


if __name__ == "__main__":
    main()
