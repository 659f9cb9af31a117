"""Per-step cost of the online update (chapter 4) and of a full online + nonlinear simulation.

Prints a table: for each estimator variant at n = 4, m = 1 (the 2D robot, h = 0.01 s, target
poles (2.11)) the median and quartiles of the wall time of one ``OnlineEstimator.update`` call
over ``--steps`` samples of closed-loop data (N = 5, the square window of Algorithm 1, for the
window variants, which at N = 5 solve a square system, so TLS = LS; the forgetting variants
have no window; the sliding window also at its default N = 200), then the wall time of a
10,000-step closed loop of the nonlinear robot (plant integration, online update, recording)
under Algorithm 1 and the recommended variant. A second table compares the per-step cost with
``offset=False`` (the dissertation's estimator), ``offset=True`` (the constant of an affine plant
fitted: one more column of ones in the data, centred by QR; Algorithm 1 and the N = 5 windows
then need one transition more, N = 6) and ``offset="auto"`` (the Wald test of
:func:`ddpp_opt.evidence.offset_test` on the last window, every window). The load average is
printed: the timings are wall times on a possibly shared machine.

    python benchmarks/bench_online.py [--steps 20000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from ddpp_opt.mechanics.robot import derive
from ddpp_opt.online import OnlineEstimator
from ddpp_opt.regression.two_step import ideal_gain
from ddpp_opt.simulate import measurement_noise, run_online

POLES = [0.8, 0.9, 0.9 + 0.05j, 0.9 - 0.05j]  # (2.11)
CASES = [
    ("algorithm1", {}),
    ("window-ls", {"window": 5}),
    ("window-tls", {"window": 5}),
    ("forgetting-ls", {}),
    ("forgetting-tls", {}),
    ("window-ls", {"window": 200}),
    ("window-tls", {"window": 200}),  # the recommended variant (its defaults)
]


def closed_loop_data(model, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Measured states and inputs of the linearized robot under F0 with excitation and noise."""
    rng = np.random.default_rng(seed)
    F0 = ideal_gain(model.A, model.B, POLES)
    v = rng.uniform(-0.05, 0.05, (1, steps))
    eps = measurement_noise(4, steps, [4e-7, 4e-7, 0, 0], rng=rng)
    x = np.zeros((4, steps + 1))
    u = np.zeros((1, steps))
    x[1, 0] = np.deg2rad(1.0)
    for k in range(steps):
        u[:, k] = F0 @ (x[:, k] + eps[:, k]) + v[:, k]
        x[:, k + 1] = model.A @ x[:, k] + model.B @ u[:, k]
    return x + eps, u


def time_updates(variant: str, options: dict, xm: np.ndarray, u: np.ndarray,
                 offset: bool | str = False) -> np.ndarray:
    if offset is not False and options.get("window") == 5:
        options = {**options, "window": 6}  # n + m + 1 with the constant
    est = OnlineEstimator(POLES, variant, offset=offset, **options)
    steps = u.shape[1]
    ts = np.empty(steps)
    clock = time.perf_counter
    est.update(xm[:, 0])
    for k in range(1, steps + 1):
        t0 = clock()
        est.update(xm[:, k], u[:, k - 1])
        ts[k - 1] = clock() - t0
    return ts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20000, help="samples per variant")
    args = parser.parse_args()
    model = derive("robot-2d", "chapter2-fit", 0.01)
    xm, u = closed_loop_data(model, args.steps)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"OnlineEstimator.update, n = 4, m = 1, {args.steps} steps per variant [us]")
    print(f"{'variant':16s} {'options':16s} {'q25':>8s} {'median':>8s} {'q75':>8s} {'mean':>8s}")
    for variant, options in CASES:
        time_updates(variant, options, xm[:, :2001], u[:, :2000])  # warm up
        ts = time_updates(variant, options, xm, u) * 1e6
        q25, med, q75 = np.percentile(ts, [25, 50, 75])
        opts = ", ".join(f"{k}={v}" for k, v in options.items()) or "-"
        print(f"{variant:16s} {opts:16s} {q25:8.1f} {med:8.1f} {q75:8.1f} {ts.mean():8.1f}")

    print(f"\nper-step cost with the offset, median [us] (q25-q75), {args.steps} steps")
    print(f"{'variant':16s} {'options':16s} {'False':>18s} {'True':>18s} {'auto':>18s} "
          f"{'True/False':>10s}")
    for variant, options in CASES:
        cells, med = [], {}
        for off in (False, True, "auto"):
            time_updates(variant, options, xm[:, :2001], u[:, :2000], off)  # warm up
            ts = time_updates(variant, options, xm, u, off) * 1e6
            q25, med[off], q75 = np.percentile(ts, [25, 50, 75])
            cells.append(f"{med[off]:6.1f} ({q25:5.1f}-{q75:5.1f})")
        opts = ", ".join(f"{k}={v}" for k, v in options.items()) or "-"
        print(f"{variant:16s} {opts:16s} {cells[0]:>18s} {cells[1]:>18s} {cells[2]:>18s} "
              f"{med[True] / med[False]:10.2f}")

    K = 10000
    rng = np.random.default_rng(1)
    v = rng.uniform(-0.05, 0.05, (1, K))
    eps = measurement_noise(4, K, [4e-7, 4e-7, 0, 0], rng=rng)
    x0 = [0.0, np.deg2rad(6.0), 0.0, 0.0]
    print(f"\nclosed loop, nonlinear 2D robot, {K} steps (h = 0.01 s, {K * 0.01:.0f} s simulated)")
    for variant in ("algorithm1", "window-tls"):
        est = OnlineEstimator(POLES, variant)
        t0 = time.perf_counter()
        run = run_online(model.plant, est, v, x0, noise=eps if variant != "algorithm1" else None)
        wall = time.perf_counter() - t0
        print(f"{variant:16s} wall {wall:6.2f} s ({wall / K * 1e6:.0f} us/step incl. plant and "
              f"recording), steps {run.steps}")


if __name__ == "__main__":
    main()
