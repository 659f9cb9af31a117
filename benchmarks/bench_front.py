"""The front door against its kernel, and eiv against N (issue 13); prints Markdown tables.

1. ``place(method="ls", solver_options={"factorization": "compressed"})`` at n = 20, m = 4,
   N = 2000 (poles, i.e. the refined realization, and a given Target; noiseless windows and
   measurement noise of 1e-3 of each state's rms, :data:`NOISE`): the wall time of
   ``place()`` against its solve (``Timings.solve``), the kernel alone and the dense lstsq on
   the explicit Kronecker matrix (:func:`ddpp_opt.bench.front_door`).
2. The verdict (``verify=True``) against the solve at n = 20, m = 4, N = 2000 and n = 4,
   m = 1, N = 400 (:func:`ddpp_opt.bench.verdict_cost`; issue 11: at most half the solve, and
   at most 1 ms at the small size).
3. ``place(method="eiv")`` against N for both backends, first and next call
   (:func:`ddpp_opt.bench.eiv_sweep`; ``bench_eiv.py`` section 0 does it in a fresh process per
   cell).

Each thread setting runs in its own process (``--threads default,1``: default = the
environment's, 1 = ``OPENBLAS_NUM_THREADS=1``).

``--qr`` prints only the QR table behind :func:`ddpp_opt.window_qr._r_factor`: LAPACK ``dgeqrf``
against ``dgeqrt`` (blocks 8 and 32) on the shapes the library factors, one BLAS thread,
median CPU time of repeated calls.

Run:  python benchmarks/bench_front.py [--quick] [--threads default,1] [--sizes 400,2000,10000]
      python benchmarks/bench_front.py --qr
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys


def child(quick: bool, sizes: list[int]) -> None:
    from ddpp_opt import bench

    print(bench.blas_threads(), flush=True)
    size = (4, 1, 200) if quick else (20, 4, 2000)
    front = [r for noise in NOISE for r in bench.front_door(
        *size, repeats=2 if quick else 9, noise=noise)]
    print(bench.front_door_markdown(front), flush=True)
    sizes_v = ((4, 1, 200),) if quick else ((20, 4, 2000), (4, 1, 400))
    print(bench.verdict_markdown([r for noise in NOISE for r in bench.verdict_cost(
        sizes_v, windows=2 if quick else 12, repeats=2 if quick else 3, noise=noise)]),
          flush=True)
    print(bench.eiv_markdown(bench.eiv_sweep(sizes, repeats=2 if quick else 5)), flush=True)


NOISE = (0.0, 1e-3)
"""Measurement noise (fraction of each state's rms) of the front-door and verdict rows: the
verdict's noise paths (bias-compensated model, sampled check) run only on noisy data."""


QR_SHAPES = ((70, 45), (200, 45), (400, 45), (400, 9), (1999, 44), (1999, 69), (2000, 240),
             (20000, 69), (880, 481), (481, 481))


def qr_table() -> str:
    """Median CPU ms of ``dgeqrf``, ``dgeqrt`` (block 8, 32) and ``_r_factor`` per shape."""
    import time

    import numpy as np
    from scipy.linalg import lapack

    from ddpp_opt.threads import single_blas_thread
    from ddpp_opt.window_qr import _r_factor

    def ms(f, M):
        reps = max(5, min(200, int(2e6 / M.size)))
        ts = []
        for _ in range(reps):
            A = M.copy(order="F")
            t0 = time.process_time()
            f(A)
            ts.append(time.process_time() - t0)
        return 1e3 * float(np.median(ts))

    lines = ["| shape | dgeqrf ms | dgeqrt(8) ms | dgeqrt(32) ms | _r_factor ms |",
             "|---|---|---|---|---|"]
    rng = np.random.default_rng(0)
    with single_blas_thread():
        for shape in QR_SHAPES:
            M = np.asfortranarray(rng.standard_normal(shape))
            lw = max(int(lapack.dgeqrf_lwork(*shape)[0]), shape[1])
            t = [ms(lambda A, lw=lw: lapack.dgeqrf(A, lwork=lw, overwrite_a=1), M)]
            t += [ms(lambda A, b=b, s=shape: lapack.dgeqrt(min(b, *s), A, overwrite_a=1), M)
                  for b in (8, 32)]
            t.append(ms(_r_factor, M))
            lines.append(f"| {shape[0]} x {shape[1]} | " + " | ".join(f"{v:.3g}" for v in t)
                         + " |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--threads", default="default,1")
    ap.add_argument("--sizes", default=None, help="eiv window lengths, comma-separated")
    ap.add_argument("--qr", action="store_true", help="only the QR table (dgeqrf / dgeqrt)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.qr:
        print(qr_table())
        return 0
    sizes = [int(s) for s in (args.sizes or ("200" if args.quick else "400,2000,10000"))
             .split(",")]
    if args.child:
        child(args.quick, sizes)
        return 0
    for th in args.threads.split(","):
        env = dict(os.environ)
        if th != "default":
            env["OPENBLAS_NUM_THREADS"] = th
        print(f"\n## threads: {th}\n", flush=True)
        cmd = [sys.executable, __file__, "--child", "--sizes", ",".join(map(str, sizes))]
        subprocess.run(cmd + (["--quick"] if args.quick else []), env=env, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
