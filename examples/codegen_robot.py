"""Generated C for the robot (issue 15): the online update as C code, in the loop of the robot.

Generates ``ddpp_step.c`` / ``ddpp_step.h`` for the Algorithm-1 runs of the chapter-4 spec
(n = 4, m = 1, N = 5) or, with ``--variant window-tls``, for its recommended run (sliding-window
TLS, N = 200, with the history check and the innovation gate), compiles them with the system
compiler, and

1. replays each run's measurements through the C step: the largest relative gain difference to
   the Python estimator and the holds that differ (none expected);
2. closes the loop of the nonlinear robot through the C step (``simulate.run_online`` with the
   :class:`~ddpp_opt.codegen.harness.CEstimator` / :class:`~ddpp_opt.codegen.window_harness.
   CWindowEstimator` adapter): first update, holds, largest tilt.

Run:  python examples/codegen_robot.py [--out DIR] [--quick] [--variant algorithm1|window-tls]
      (--quick: -O0 and one run only; without a C compiler the code is only generated)
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ddpp_opt.codegen import estimator_of, generate
from ddpp_opt.codegen.harness import CFLAGS, CEstimator, CStep, compile_shared, find_compiler
from ddpp_opt.codegen.replay import chapter4_runs, compare
from ddpp_opt.codegen.window_harness import CWindowEstimator, CWindowStep
from ddpp_opt.codegen.window_harness import compare as compare_window
from ddpp_opt.simulate import run_online

SPEC = Path(__file__).resolve().parent.parent / "formulations" / "chapter-4-online.toml"
RECOMMENDED = "sliding-window TLS (recommended), noisy"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="folder for the C files (default: temporary)")
    ap.add_argument("--quick", action="store_true", help="-O0 and one run only")
    ap.add_argument("--variant", choices=("algorithm1", "window-tls"), default="algorithm1")
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ddpp_codegen_"))
    window = args.variant == "window-tls"
    est = estimator_of(SPEC, RECOMMENDED if window else None)
    code = generate(est, out)
    print(f"generated {code.source.name} and {code.header.name} in {out}: n = {code.n}, "
          f"m = {code.m}, N = {code.window}, state {code.state_bytes} bytes")
    if find_compiler() is None:
        print("no C compiler found (set $CC): the code is generated, not run")
        return
    flags = ("-O0", *CFLAGS[1:]) if args.quick else CFLAGS
    lib = compile_shared(code, flags=flags)
    step: Any = CWindowStep(code, lib) if window else CStep(code, lib)
    labels = (RECOMMENDED,) if window else (
        ("Algorithm 1, noise-free (Figs. 4.2-4.3)",) if args.quick else None)
    for data in chapter4_runs(SPEC, labels):
        r = (compare_window if window else compare)(step, est, data)
        print(f"{r['label']}: {r['steps']} steps, max relative gain difference "
              f"{r['max_rel_F']:.2g}, holds differing: {len(r['hold_mismatches'])}")
        adapter = CWindowEstimator(est, step) if window else CEstimator(est, step)
        run = run_online(data["plant"], adapter, data["v"], data["x0"],
                         noise=data["noise"], x_max=1e6)
        held = {k: v for k, v in run.hold_counts.items() if v}
        print(f"  C in the loop: first update k = {run.first_update_k}, holds {held}, "
              f"max tilt {np.degrees(np.max(np.abs(run.x[1]))):.2f} deg over {run.steps} steps"
              + ("" if run.diverged_k is None else f" (diverged at k = {run.diverged_k})"))


if __name__ == "__main__":
    main()
