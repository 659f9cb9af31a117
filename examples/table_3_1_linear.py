"""Table 3.1 (a)-(d) on the linear model (3.31): LS, TLS and TLS + prefilter under noise.

The plant is the printed discrete model (3.31) (with the A1 typo corrected, see
docs/readings.md) under the initial gains (3.35), x(0) = 0, v1 ~ U(-0.5, 0.5),
v2 ~ U(-0.1, 0.1), window k = 50..450 (i = 50, N = 400), target poles (3.33)-(3.34), and
measurement noise with standard deviations 1e-3 (theta_w), 1e-4 (dtheta_b) and 1e-4 (phi):
the printed "sigma^2" values read as sigma, the reading that reproduces the table.

Run:  python examples/table_3_1_linear.py [--seeds 20]
"""

from __future__ import annotations

import argparse

import numpy as np

import ddpp_opt
from ddpp_opt import metrics, signals
from ddpp_opt.mechanics.robot import printed
from ddpp_opt.simulate import LinearPlant, simulate

H = 0.1
M = printed("3.31")  # (3.31) and the initial gains (3.35)
SUBSYSTEMS = {
    1: {"A": M["A1"], "B": M["B1"], "F": M["F1"], "poles": [6.0355e-5, 0.5253, 0.5745, 0.7630],
        "v": 0.5, "noise": [1e-3, 0, 0, 1e-4]},  # (3.33)
    2: {"A": M["A2"], "B": M["B2"], "F": M["F2"], "poles": [6.0426e-5, 0.7835], "v": 0.1,
        "noise": [1e-4, 0]},  # (3.34)
}
COLUMNS = [("(a) LS noiseless", "ls", None, False), ("(b) LS", "ls", None, True),
           ("(c) TLS", "tls", None, True), ("(d) TLS+PF", "tls", 6, True)]
PRINTED = {  # Table 3.1: dlambda(A_d), dA, dB, dlambda(A), dG per subsystem and column
    1: {"(a) LS noiseless": (0.0007, 0.0016, 0.0000, 0.0000, 0.0082),
        "(b) LS": (0.4597, 36.295, 0.3400, 0.3920, 629.67),
        "(c) TLS": (0.1367, 1.6678, 0.0481, 0.0194, 44.718),
        "(d) TLS+PF": (0.0466, 1.8763, 0.0415, 0.0177, 29.324)},
    2: {"(a) LS noiseless": (0.0000, 0.0000, 0.0000, 0.0000, 0.0002),
        "(b) LS": (0.0092, 0.0288, 0.0031, 0.0090, 0.0525),
        "(c) TLS": (0.0024, 0.0064, 0.0002, 0.0012, 0.0073),
        "(d) TLS+PF": (0.0007, 0.0005, 0.0002, 0.0004, 0.0019)},
}


def run(sub: int, seed: int) -> dict[str, dict[str, float]]:
    s = SUBSYSTEMS[sub]
    n = s["A"].shape[0]
    v = signals.uniform(1, 460, -s["v"], s["v"], rng=seed)
    out = {}
    for label, method, pf, noisy in COLUMNS:
        traj = simulate(LinearPlant(s["A"], s["B"], H), s["F"], v, np.zeros(n),
                        noise_std=s["noise"] if noisy else None, rng=seed + 10_000)
        p = ddpp_opt.place(traj, s["poles"], method=method, prefilter=pf, start=50, length=400)
        out[label] = metrics.evaluate(p.F, p.A, p.B, s["A"], s["B"], s["poles"], h=H)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    seeds = range(ap.parse_args().seeds)
    for sub in (1, 2):
        runs = [run(sub, seed) for seed in seeds]
        print(f"\nSubsystem {sub}: median over {len(seeds)} seeds (printed Table 3.1 in brackets)")
        print(f"{'column':18s}" + "".join(f"{k:>22s}" for k in metrics.METRICS))
        for label, *_ in COLUMNS:
            med = [np.median([r[label][k] for r in runs]) for k in metrics.METRICS]
            cells = [f"{m:.4g} [{p:g}]" for m, p in zip(med, PRINTED[sub][label])]
            print(f"{label:18s}" + "".join(f"{c:>22s}" for c in cells))


if __name__ == "__main__":
    main()
