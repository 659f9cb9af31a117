"""Symbolic mechanics: Euler-Lagrange derivation (CasADi) and the self-balancing robot.

Importing this package imports CasADi; ``import ddpp_opt`` does not import it.
"""

from __future__ import annotations

from .lagrangian import EquationsOfMotion as EquationsOfMotion
from .lagrangian import c2d as c2d
from .lagrangian import euler_lagrange as euler_lagrange
from .lagrangian import linearize as linearize
from .robot import PRESETS as PRESETS
from .robot import DiscreteModel as DiscreteModel
from .robot import RobotModel as RobotModel
from .robot import RobotParams as RobotParams
from .robot import build as build
from .robot import derive as derive
from .robot import preset as preset
from .robot import printed as printed
from .robot import robot_2d as robot_2d
from .robot import robot_3d as robot_3d

__all__ = [
    "PRESETS",
    "DiscreteModel",
    "EquationsOfMotion",
    "RobotModel",
    "RobotParams",
    "build",
    "c2d",
    "derive",
    "euler_lagrange",
    "linearize",
    "preset",
    "printed",
    "robot_2d",
    "robot_3d",
]
