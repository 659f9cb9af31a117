"""Place poles from logged data in a CSV file (one row per sample, header x:NAME / u:NAME).

The example first writes a log of the linear model (3.31) under the initial gain (3.35) with
measurement noise, then reads it back and places the poles with ``method="auto"`` (the default
of ``ddpp place``), as a user with a real log would: it finds the measurement noise in the data,
fits the errors-in-variables model with the noise level it estimated, and reports the
independent verdict on the gain (the CLI equivalent is printed at the end).

Run:  python examples/place_from_csv.py [path.csv]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import ddpp_opt
from ddpp_opt import signals
from ddpp_opt.mechanics.robot import printed
from ddpp_opt.simulate import LinearPlant, simulate


def write_log(path: Path) -> None:
    m = printed("3.31")
    traj = simulate(LinearPlant(m["A1"], m["B1"], 0.1), m["F1"],
                    signals.uniform(1, 460, -0.5, 0.5, rng=1), np.zeros(4),
                    noise_std=[1e-3, 0, 0, 1e-4], rng=2,
                    state_names=("theta_w", "theta_b", "dtheta_w", "dtheta_b"),
                    input_names=("u1",))
    traj.save(path)


def main() -> None:
    path = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("robot_log.csv")
    if not path.exists():
        write_log(path)
        print(f"wrote a simulated log to {path}")
    traj = ddpp_opt.load(path)
    poles = [6.0355e-5, 0.5253, 0.5745, 0.7630]  # (3.33)
    p = ddpp_opt.place(traj, poles, method="auto", start=50, length=400)
    print(f"method: {p.method} ({p.info['auto']})")
    print(f"status: {p.status.value} ({p.message})")
    print(f"rank {p.rank}/{p.rank_needed}, cond X {p.cond_X:.3g}, cond T {p.cond_T:.3g}")
    np.set_printoptions(precision=4, suppress=True)
    print("F =", p.F)
    print("A =\n", p.A)
    print("B =", p.B.ravel())
    print(f"\nsame from the shell:\n  ddpp place {path} --poles "
          f"{','.join(map(str, poles))} --start 50 --length 400")


if __name__ == "__main__":
    main()
