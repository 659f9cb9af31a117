"""ddpp_opt: data-driven pole placement as structured regression.

From measured states and inputs of a plant under state feedback ``u = F x + v``, find the gain
F that puts the closed-loop poles at a prescribed set and identify the model (A, B) at the
same time (the identity (1.8)-(1.19) of the dissertation).

``import ddpp_opt`` does not import CVXPY or CasADi; backends load them when used.
"""

from __future__ import annotations

from . import errors as errors
from . import evidence as evidence
from . import metrics as metrics
from .data import Trajectory as Trajectory
from .data import load as load
from .errors import DDPPError as DDPPError
from .identity import IdentityProblem as IdentityProblem
from .online import OnlineEstimator as OnlineEstimator
from .online import OnlineStep as OnlineStep
from .place import place as place
from .prefilter import fir_matrix as fir_matrix
from .regression import EIV as EIV
from .regression import IV as IV
from .regression import LS as LS
from .regression import REGISTRY as REGISTRY
from .regression import TLS as TLS
from .regression import Formulation as Formulation
from .regression import Ridge as Ridge
from .regression import StableT as StableT
from .regression import TwoStep as TwoStep
from .result import Placement as Placement
from .result import Status as Status
from .result import Timings as Timings
from .scaling import Scaling as Scaling
from .target import Target as Target

__version__ = "0.1.0"

__all__ = [
    "EIV",
    "IV",
    "LS",
    "OnlineEstimator",
    "OnlineStep",
    "REGISTRY",
    "Ridge",
    "Scaling",
    "StableT",
    "TLS",
    "DDPPError",
    "Formulation",
    "IdentityProblem",
    "Placement",
    "Status",
    "Target",
    "Timings",
    "Trajectory",
    "TwoStep",
    "errors",
    "evidence",
    "fir_matrix",
    "load",
    "metrics",
    "place",
]
