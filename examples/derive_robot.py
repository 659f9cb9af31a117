"""Derive the self-balancing robot symbolically (CasADi: Lagrangian -> Euler-Lagrange ->
linearization -> zero-order hold) and print its discrete model (3.28)-(3.31).

Run:  python examples/derive_robot.py [robot-3d|robot-2d] [preset] [h]
"""

from __future__ import annotations

import sys

import numpy as np

from ddpp_opt.mechanics.robot import derive


def main() -> None:
    model = sys.argv[1] if len(sys.argv) > 1 else "robot-3d"
    preset = sys.argv[2] if len(sys.argv) > 2 else ("chapter3" if model == "robot-3d"
                                                    else "chapter2-fit")
    h = float(sys.argv[3]) if len(sys.argv) > 3 else (0.1 if model == "robot-3d" else 0.01)
    d = derive(model, preset, h)
    np.set_printoptions(precision=4, suppress=True, linewidth=120)
    print(f"{model} ({preset}), h = {h} s; states {d.states}, inputs {d.inputs}")
    print("continuous Ac =\n", d.Ac)
    print("continuous Bc =\n", d.Bc)
    print("discrete A =\n", d.A)
    print("discrete B =\n", d.B)
    print("eig(A) =", np.linalg.eigvals(d.A))


if __name__ == "__main__":
    main()
