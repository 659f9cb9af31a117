"""Per-step cost of the generated C step (issue 15) beside the Python ``OnlineEstimator.update``.

Generates the C of Algorithm 1 (n = 4, m = 1, N = 5) and of the recommended variant (`window-tls`,
N = 200) for the chapter-4 robot (formulations/chapter-4-online.toml), compiles a small C
main with ``gcc -O2 -std=c99`` that times each of ``--steps`` calls of ``ddpp_step_step`` on
closed-loop data (the robot's linearization under the ideal gain with excitation and
measurement noise, sigma = 0.4e-6, read from a binary file), and prints the median and
quartiles beside those of the Python update on the same data, in one run (each binary runs
:data:`RUNS_PER_BUILD` times; the middle run is reported). The load average is printed:
wall times on a possibly shared machine.

    python benchmarks/bench_codegen.py [--steps 10000] [--out DIR] [--cflags "-O2 -std=c99"]
        [--variant algorithm1,window-tls] [--work static,stack] [--order natural|sparse]
        [--method auto|structured|dense]

``--variant`` lists the variants to time (default both: Algorithm 1 and the spec's run
"sliding-window TLS (recommended), noisy": N = 200, check "history", gate 6); ``--work``
the placements of the intermediates (the state struct, the default; or the stack), each its
own build; ``--order`` and ``--method`` are options of Algorithm 1's solve.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from ddpp_opt.codegen import estimator_of, generate
from ddpp_opt.codegen.harness import find_compiler
from ddpp_opt.online import load_spec
from ddpp_opt.regression.two_step import ideal_gain
from ddpp_opt.simulate import measurement_noise

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "formulations" / "chapter-4-online.toml"
RUNS = {"algorithm1": None, "window-tls": "sliding-window TLS (recommended), noisy"}
RUNS_PER_BUILD = 3
"""Each binary times all steps this many times; the run with the middle median is reported
(the first run after a build was up to 1.4x slower on the shared machine)."""

MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "ddpp_step.h"
static double now_ns(void) {
  struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec;
}
static int cmp(const void* a, const void* b) {
  double x = *(const double*) a, y = *(const double*) b; return (x > y) - (x < y);
}
int main(int argc, char** argv) {
  static ddpp_step_state s;
  long K = atol(argv[2]), k, updates = 0;
  int n = DDPP_STEP_N, m = DDPP_STEP_M;
  double* data = malloc(sizeof(double) * K * (n + m));
  double* t = malloc(sizeof(double) * K);
  double F[DDPP_STEP_N * DDPP_STEP_M];
  FILE* f = fopen(argv[1], "rb");
  if (!f || fread(data, sizeof(double), K * (n + m), f) != (size_t) (K * (n + m))) return 2;
  fclose(f);
  ddpp_step_init(&s);
  for (k = 0; k < K; ++k) {
    double t0 = now_ns();
    int st = ddpp_step_step(&s, data + k * (n + m), k ? data + (k - 1) * (n + m) + n : 0, F);
    t[k] = now_ns() - t0;
    updates += st == DDPP_STEP_UPDATED;
  }
  qsort(t, K, sizeof(double), cmp);
  printf("%.1f %.1f %.1f %ld %d %.1f %.1f\n", t[K / 2], t[K / 4], t[3 * K / 4], updates,
         (int) sizeof(ddpp_step_state), t[K - 1 - K / 100], t[K - 1]);
  return 0;
}
"""


def closed_loop_data(steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Measured states (n, K) and inputs (m, K) of the robot's linearization under F0."""
    spec = load_spec(SPEC)
    _, A, B, _, _ = spec.plant.build()
    rng = np.random.default_rng(seed)
    F0 = ideal_gain(A, B, list(spec.experiment.poles))
    v = rng.uniform(-0.05, 0.05, (1, steps))
    eps = measurement_noise(4, steps - 1, [4e-7, 4e-7, 0, 0], rng=rng)
    x = np.zeros((4, steps))
    u = np.zeros((1, steps))
    x[1, 0] = np.deg2rad(1.0)
    for k in range(steps - 1):
        u[:, k] = F0 @ (x[:, k] + eps[:, k]) + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x + eps, u


def time_python(xm: np.ndarray, u: np.ndarray, variant: str = "algorithm1"
                ) -> tuple[np.ndarray, int]:
    est = estimator_of(SPEC, RUNS[variant])
    t = np.empty(xm.shape[1])
    for k in range(xm.shape[1]):
        t0 = time.perf_counter_ns()
        est.update(xm[:, k], u[:, k - 1] if k else None)
        t[k] = time.perf_counter_ns() - t0
    return t, est.updates


def time_c(out: Path, xm: np.ndarray, u: np.ndarray, cflags: list[str],
           static_work: bool = True, variant: str = "algorithm1", **options: str) -> list[str]:
    """Build one variant's step with ``generate(..., **options)`` and time it in C."""
    cc = find_compiler()
    if cc is None:
        raise SystemExit("no C compiler (gcc/cc or $CC): cannot run the C benchmark")
    out.mkdir(parents=True, exist_ok=True)
    est = estimator_of(SPEC, RUNS[variant])
    code = generate(est, out, static_work=static_work,
                    **(options if variant == "algorithm1" else {}))
    (out / "bench_main.c").write_text(MAIN)
    data = out / "data.bin"
    np.ascontiguousarray(np.vstack([xm, u]).T).tofile(data)
    exe = out / "bench_step"
    t0 = time.perf_counter()
    subprocess.run([cc, *cflags, "-D_POSIX_C_SOURCE=199309L", f"-I{out}", "-o", str(exe),
                    str(out / "bench_main.c"), str(code.source), "-lm"], check=True)
    print(f"compiled {code.source.name} ({code.instructions} SX instructions) with "
          f"{' '.join(cflags)} in {time.perf_counter() - t0:.0f} s")
    runs = [subprocess.run([str(exe), str(data), str(xm.shape[1])], capture_output=True,
                           text=True, check=True).stdout.split() for _ in range(RUNS_PER_BUILD)]
    return sorted(runs, key=lambda r: float(r[0]))[RUNS_PER_BUILD // 2]  # the middle run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--out", default=None, help="folder for the generated code (default: temp)")
    ap.add_argument("--cflags", default="-O2 -std=c99", help="compiler flags of the C main")
    ap.add_argument("--variant", default=",".join(RUNS),
                    help=f"comma-separated variants to time, of {', '.join(RUNS)}")
    ap.add_argument("--work", default="static",
                    help="comma-separated placements of the intermediates: static (the state "
                         "struct), stack")
    ap.add_argument("--order", choices=("natural", "sparse"), default="natural",
                    help="Algorithm 1: column order of the dense elimination")
    ap.add_argument("--method", choices=("auto", "structured", "dense"), default="auto",
                    help="Algorithm 1: the solve (generate(method=...))")
    args = ap.parse_args()
    variants, works = args.variant.split(","), args.work.split(",")
    for v in variants:
        if v not in RUNS:
            ap.error(f"--variant: unknown variant {v!r} (choose from {', '.join(RUNS)})")
    xm, u = closed_loop_data(args.steps)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="ddpp_codegen_"))
    rows = [(v, w, time_c(out / f"{v}-{w}", xm, u, args.cflags.split(), w != "stack", v,
                          order=args.order, method=args.method))
            for v in variants for w in works]
    python = {v: time_python(xm, u, v) for v in variants}
    print(f"load average {os.getloadavg()[0]:.2f}; {args.steps} steps, n = 4, m = 1 "
          f"(Algorithm 1: N = 5, window-tls: N = 200); {args.cflags}")
    print("| step | median us | q1 us | q3 us | p99 us | max us | updates | state B |")
    print("|---|---|---|---|---|---|---|---|")
    for v, w, (med, q1, q3, c_updates, size, p99, top) in rows:
        opts = f"{args.method}, {args.order}, " if v == "algorithm1" else ""
        print(f"| C {v} ({opts}{w}) | {float(med) / 1e3:.2f} | {float(q1) / 1e3:.2f} | "
              f"{float(q3) / 1e3:.2f} | {float(p99) / 1e3:.2f} | {float(top) / 1e3:.2f} | "
              f"{int(c_updates)} | {int(size)} |")
    for v, (tp, p_updates) in python.items():
        q = np.percentile(tp, [50, 25, 75, 99]) / 1e3
        print(f"| Python {v} update | {q[0]:.2f} | {q[1]:.2f} | {q[2]:.2f} | {q[3]:.2f} | "
              f"{tp.max() / 1e3:.2f} | {p_updates} | |")
    for v, w, (med, *_) in rows:
        target = 2.0 if v == "algorithm1" else 10.0
        print(f"target (issue 15): {v} ({w}) <= {target:g} us per step in C: "
              f"{'met' if float(med) <= target * 1e3 else 'NOT met'}")


if __name__ == "__main__":
    main()
