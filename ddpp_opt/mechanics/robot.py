"""The self-balancing robot of Appendix A, written as energies and forces only.

Two models, both derived by :func:`~ddpp_opt.mechanics.lagrangian.euler_lagrange`:

``robot-3d``
    Generalized coordinates ``(theta_w, theta_b, phi)`` (A.2.1), DC motors (A.38)-(A.59),
    inputs ``u = (u1, u2)`` mapped onto the motor voltages (A.55). State order (3.25):
    ``[theta_w, theta_b, dtheta_w, dtheta_b, phi, dphi]``.
``robot-2d``
    Planar restriction (A.4) in the coordinates ``(theta_m, theta_b)`` of (2.1), state order
    ``[theta_m, theta_b, dtheta_m, dtheta_b]``; either DC motors or the current-driven torque
    ``a u - c dtheta_m`` of (2.4).

The dissertation's printed values are not self-consistent; the readings used by each preset and
the evidence for them are in ``docs/mechanics.md``. In short:

* ``chapter3`` reproduces every printed digit of (3.31) with ``d_b`` from (A.48)
  (``g_r^2 K_t K_e / R_m + g_r d_m``) and the input scaling of (3.26) (generalized force
  ``b_v u1``, i.e. ``u1 = v_r + v_l``), not the ``2 b_v`` of (A.64). ``chapter3-appendix`` is
  the same robot with the (A.55)/(A.64) inputs ``u1 = (v_r + v_l)/2`` (``B`` doubled).
* ``chapter2`` is Case 4 of A.4 (rotor speed ``g_r dtheta_m + dtheta_b``, (A.238)) with each
  wheel/motor counted once and ``a = 6.28e-2`` (the printed ``6.28e-7`` is an exponent typo).
  ``chapter2-fit`` moves ``J_m, J_b, r`` within the rounding of their printed values so that
  every printed digit of (2.9) comes out. ``chapter2-printed`` is (2.9)/(2.10) as printed.
* The printed (2.9)/(2.10) use the state order ``[theta_b, theta_m, dtheta_b, dtheta_m]``
  (gravity acts on the first column), not (2.1); all ``robot-2d`` models here use (2.1).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import scipy.linalg

from ..errors import InvalidParameterError
from ..validate import as_float, check_choice
from .lagrangian import EquationsOfMotion, c2d, euler_lagrange, linearize

__all__ = [
    "MODELS",
    "PRESETS",
    "DiscreteModel",
    "RobotModel",
    "RobotParams",
    "build",
    "derive",
    "preset",
    "printed",
    "robot_2d",
    "robot_3d",
]

STATES_3D = ("theta_w", "theta_b", "dtheta_w", "dtheta_b", "phi", "dphi")  # (3.25)
STATES_2D = ("theta_m", "theta_b", "dtheta_m", "dtheta_b")  # (2.1)
# Index map from x = [q; qdot] = [th_w, th_b, phi, dth_w, dth_b, dphi] to the (3.25) order.
_ORDER_3D = (0, 1, 3, 4, 2, 5)


@dataclass(frozen=True)
class RobotParams:
    """Physical parameters and modelling choices of the self-balancing robot (Table A.1).

    Parameters
    ----------
    g, Mb, Mw, r, Jw, l, Jb : float
        Gravity [m/s^2], body mass [kg], wheel mass [kg], wheel radius [m], wheel inertia
        [kg m^2], wheel axis to body centre of gravity [m], body pitch inertia [kg m^2].
    Jm, gr : float
        Motor rotor inertia [kg m^2] and gear ratio. ``Jm = 0`` drops the motor inertia
        (the ``J-bar`` of (A.136)-(A.139)).
    Jphi, d : float
        Body yaw inertia [kg m^2] and half the wheel distance ``d = w / 2`` [m] (3-D only).
    actuator : {"dc", "torque"}
        ``"dc"``: DC motors (A.38)-(A.48), per motor ``tau = b_v v - d_b dtheta_m - d_w dtheta_w``.
        ``"torque"``: the current-driven motor of (2.4), ``tau = a u - c dtheta_m``.
    Rm, Ke, Kt, dm, dw : float
        Armature resistance [Ohm], back-EMF constant [V s/rad], torque constant [N m/A]
        (``None``: ``Kt = Ke``, (A.44)), motor friction, wheel-floor friction.
    motor_friction : {"A.48", "A.161"}
        ``d_b = g_r^2 K_t K_e / R_m + g_r d_m`` (A.48) or ``... + d_m`` (A.161).
    input_gain : float
        Motor commands ``v_r = k (u1 + u2)``, ``v_l = k (u1 - u2)`` (voltage, or current for
        ``actuator="torque"``). ``k = 1`` is (A.55) (``u1 = (v_r + v_l)/2``, generalized force
        ``2 b_v u1`` as in (A.64)); ``k = 1/2`` is the reading of (3.26) (``u1 = v_r + v_l``,
        generalized force ``b_v u1``). 2-D: ``u2 = 0``.
    a, c : float
        Current-to-torque gain [N m/A] and axis friction [kg m^2/s] (``actuator="torque"``).
    wheels : {1, 2}
        Number of wheel/motor pairs counted by the 2-D model (the 3-D model always has two).
    rotor_pitch : bool
        Rotor angular velocity ``g_r dtheta_m + dtheta_b`` (the models "in [9, 28]": (A.92),
        (A.238)) instead of ``g_r dtheta_m`` ((A.18), Case 1/2).
    inertia_scale : float
        Factor on the whole kinetic energy, i.e. on the mass matrix ``M(q)`` (the potential
        energy is unchanged). The "uncertain" model (3.32) is ``J1 / 1.1, J2 / 1.1``.
    """

    g: float
    Mb: float
    Mw: float
    r: float
    Jw: float
    l: float
    Jb: float
    Jm: float
    gr: float
    Jphi: float = 0.0
    d: float = 0.0
    actuator: str = "dc"
    Rm: float = 1.0
    Ke: float = 0.0
    Kt: float | None = None
    dm: float = 0.0
    dw: float = 0.0
    motor_friction: str = "A.48"
    input_gain: float = 1.0
    a: float = 0.0
    c: float = 0.0
    wheels: int = 2
    rotor_pitch: bool = False
    inertia_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("actuator", "motor_friction", "wheels", "rotor_pitch") or v is None:
                continue
            as_float(f.name, v, lo=0.0)
        check_choice("actuator", self.actuator, ("dc", "torque"))
        check_choice("motor_friction", self.motor_friction, ("A.48", "A.161"))
        if self.wheels not in (1, 2):
            raise InvalidParameterError(f"wheels: expected 1 or 2, got {self.wheels!r}")
        for name in ("Mb", "r", "l", "gr", "input_gain", "inertia_scale"):
            as_float(name, getattr(self, name), lo=0.0, lo_open=True)
        if self.actuator == "dc":
            as_float("Rm", self.Rm, lo=0.0, lo_open=True)

    @property
    def bv(self) -> float:
        """Voltage-to-wheel-torque gain ``b_v = g_r K_t / R_m`` (A.47)."""
        kt = self.Ke if self.Kt is None else self.Kt
        return self.gr * kt / self.Rm

    @property
    def db(self) -> float:
        """Viscous coefficient on ``dtheta_m``: (A.48) or (A.161), see ``motor_friction``."""
        kt = self.Ke if self.Kt is None else self.Kt
        friction = self.gr * self.dm if self.motor_friction == "A.48" else self.dm
        return self.gr**2 * kt * self.Ke / self.Rm + friction

    def replace(self, **changes: Any) -> RobotParams:
        """Return a copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


_CH3 = RobotParams(  # Section 3.3.1
    g=9.81, Mb=0.5, Mw=0.07, r=0.025, Jw=8.75e-5, d=0.06, l=0.1073, Jb=6.7e-3, Jphi=6e-4,
    Jm=1.3e-4, Rm=0.035, Ke=0.02, gr=30.0, dm=0.0022, dw=0.0, input_gain=0.5,
)
_CH2 = RobotParams(  # Section 2.2, with a = 6.28e-2 (printed 6.28e-7)
    g=9.81, Mw=0.071, Mb=0.5392, Jb=2.16e-3, Jw=8.63e-6, Jm=1.3e-7, l=0.1073, r=0.0249,
    c=1e-4, gr=30.0, a=6.28e-2, actuator="torque", wheels=1, rotor_pitch=True,
)

#: Named parameter sets per model (see ``docs/mechanics.md`` for the readings).
PRESETS: dict[str, dict[str, RobotParams]] = {
    "robot-3d": {
        "chapter3": _CH3,
        "chapter3-appendix": _CH3.replace(input_gain=1.0),
        "chapter3-nomotor": _CH3.replace(Jm=0.0),
        "chapter3-uncertain": _CH3.replace(inertia_scale=1 / 1.1),  # (3.32)
    },
    "robot-2d": {
        "chapter2": _CH2,
        "chapter2-fit": _CH2.replace(Jm=1.2995e-7, Jb=2.1631e-3, r=0.024859),
        "chapter2-nomotor": _CH2.replace(Jm=0.0),
        "chapter3": _CH3,
        "chapter3-appendix": _CH3.replace(input_gain=1.0),
    },
}
_PRINTED = ("chapter2-printed",)
MODELS = tuple(PRESETS)


def preset(model: str, name: str) -> RobotParams:
    """Return the parameter set ``name`` of ``model`` (``"robot-3d"`` or ``"robot-2d"``).

    Raises
    ------
    InvalidParameterError
        Unknown model or preset; the message lists the valid names.
    """
    check_choice("model", model, MODELS)
    return PRESETS[model][check_choice("preset", name, tuple(PRESETS[model]))]


@dataclass(frozen=True)
class RobotModel:
    """Continuous-time nonlinear robot model.

    Attributes
    ----------
    eom : EquationsOfMotion
        Equations of motion in the Lagrangian state ``[q; qdot]``.
    f : casadi.Function
        ``xdot = f(x, u)`` in the published state order ``states``.
    states, inputs : tuple of str
        State and input names.
    params : RobotParams
        The parameters used.
    """

    eom: EquationsOfMotion
    f: Any
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    params: RobotParams


def _motor_torque(p: RobotParams, v: Any, dth_m: Any, dth_w: Any) -> Any:
    """Torque one motor applies between body and wheel for the command ``v``."""
    if p.actuator == "dc":
        return p.bv * v - p.db * dth_m - p.dw * dth_w  # (A.46), (A.47), (A.48)
    return p.a * v - p.c * dth_m  # (2.4): zeta = a, D = diag(c, 0)


def robot_3d(p: RobotParams) -> RobotModel:
    """Build the 3-D robot (A.2) from its energies and motor torques.

    The generalized forces follow from the virtual work of the two motor torques acting between
    body and wheel, ``Q = tau_r d(theta_mr)/dq + tau_l d(theta_ml)/dq`` (A.35)-(A.37).

    Parameters
    ----------
    p : RobotParams
        Parameters with ``actuator="dc"`` and ``d > 0``.

    Returns
    -------
    RobotModel
        States (3.25), inputs ``(u1, u2)`` (A.55).
    """
    if not isinstance(p, RobotParams):
        raise InvalidParameterError(f"p: expected RobotParams, got {type(p).__name__}")
    if p.actuator != "dc" or p.d <= 0:
        raise InvalidParameterError(
            f"p: the 3-D robot needs actuator='dc' and d > 0, got actuator={p.actuator!r}, "
            f"d={p.d}")
    q, qd, u = ca.SX.sym("q", 3), ca.SX.sym("qdot", 3), ca.SX.sym("u", 2)
    th_w, th_b, phi = q[0], q[1], q[2]
    dth_w, dth_b, dphi = qd[0], qd[1], qd[2]
    k = p.d / p.r
    th_wr, th_wl = th_w + k * phi, th_w - k * phi          # (A.5), (A.6)
    th_mr, th_ml = th_wr - th_b, th_wl - th_b              # (A.1)-(A.2)
    dth_wr, dth_wl = ca.jtimes(th_wr, q, qd), ca.jtimes(th_wl, q, qd)
    dth_mr, dth_ml = ca.jtimes(th_mr, q, qd), ca.jtimes(th_ml, q, qd)
    # wheel centre speeds (A.15)-(A.16); body centre-of-gravity velocity (A.17) in the frame
    # turning with phi: forward, lateral and vertical components, (A.22)
    v_r, v_l = p.r * dth_w + p.d * dphi, p.r * dth_w - p.d * dphi
    vb = ca.vertcat(p.r * dth_w + p.l * dth_b * ca.cos(th_b), p.l * dphi * ca.sin(th_b),
                    -p.l * dth_b * ca.sin(th_b))
    rot = dth_b if p.rotor_pitch else 0
    T = (0.5 * p.Mw * (v_r**2 + v_l**2) + 0.5 * p.Jw * (dth_wr**2 + dth_wl**2)
         + 0.5 * p.Jm * ((p.gr * dth_mr + rot) ** 2 + (p.gr * dth_ml + rot) ** 2)  # (A.18)
         + 0.5 * p.Mb * ca.sumsqr(vb) + 0.5 * p.Jb * dth_b**2 + 0.5 * p.Jphi * dphi**2)
    T = p.inertia_scale * T
    V = 2 * p.Mw * p.g * p.r + p.Mb * p.g * (p.r + p.l * ca.cos(th_b))  # (A.20)
    volt_r = p.input_gain * (u[0] + u[1])  # (A.55)
    volt_l = p.input_gain * (u[0] - u[1])
    tau_r = _motor_torque(p, volt_r, dth_mr, dth_wr)
    tau_l = _motor_torque(p, volt_l, dth_ml, dth_wl)
    Q = ca.gradient(th_mr, q) * tau_r + ca.gradient(th_ml, q) * tau_l
    eom = euler_lagrange(q, qd, T, V, Q, u)
    return RobotModel(eom, _reorder(eom.f, _ORDER_3D), STATES_3D, ("u1", "u2"), p)


def robot_2d(p: RobotParams) -> RobotModel:
    """Build the planar robot (A.4) in the coordinates ``(theta_m, theta_b)`` of (2.1).

    ``theta_w = theta_m + theta_b`` (A.189); each of ``p.wheels`` wheel/motor pairs adds its
    energies and its torque ``tau`` acting on ``theta_m``, ``Q = wheels * tau * [1, 0]``.

    Parameters
    ----------
    p : RobotParams

    Returns
    -------
    RobotModel
        States (2.1), one input ``u`` (``u = v_r = v_l`` (A.210) scaled by ``input_gain``, or
        the current of (2.4)).
    """
    if not isinstance(p, RobotParams):
        raise InvalidParameterError(f"p: expected RobotParams, got {type(p).__name__}")
    q, qd, u = ca.SX.sym("q", 2), ca.SX.sym("qdot", 2), ca.SX.sym("u", 1)
    th_b = q[1]
    dth_m, dth_b = qd[0], qd[1]
    dth_w = dth_m + dth_b
    rot = dth_b if p.rotor_pitch else 0
    n = p.wheels
    T = (n * (0.5 * p.Mw * (p.r * dth_w) ** 2 + 0.5 * p.Jw * dth_w**2
              + 0.5 * p.Jm * (p.gr * dth_m + rot) ** 2)                      # (A.238)
         + 0.5 * p.Mb * ((p.r * dth_w + p.l * dth_b * ca.cos(th_b)) ** 2
                         + (p.l * dth_b * ca.sin(th_b)) ** 2)                # (A.198)
         + 0.5 * p.Jb * dth_b**2)
    T = p.inertia_scale * T
    V = n * p.Mw * p.g * p.r + p.Mb * p.g * (p.r + p.l * ca.cos(th_b))      # (A.199)
    tau = _motor_torque(p, p.input_gain * u[0], dth_m, dth_w)
    Q = ca.vertcat(n * tau, 0)
    eom = euler_lagrange(q, qd, T, V, Q, u)
    return RobotModel(eom, eom.f, STATES_2D, ("u",), p)


def _reorder(f: Any, order: tuple[int, ...]) -> Any:
    """``f`` in the state order ``x_new[i] = x_old[order[i]]``."""
    n = len(order)
    inv = np.argsort(order)
    x, u = ca.SX.sym("x", n), ca.SX.sym("u", f.size1_in(1))
    xdot = f(x[[int(i) for i in inv]], u)
    return ca.Function("f", [x, u], [xdot[list(order)]], ["x", "u"], ["xdot"])


def build(model: str, params: RobotParams | str) -> RobotModel:
    """Build ``model`` (``"robot-3d"`` / ``"robot-2d"``) from parameters or a preset name."""
    check_choice("model", model, MODELS)
    p = preset(model, params) if isinstance(params, str) else params
    return robot_3d(p) if model == "robot-3d" else robot_2d(p)


@dataclass(frozen=True, eq=False)
class DiscreteModel:
    """Linearized, zero-order-hold discretized robot model.

    Attributes
    ----------
    A, B : ndarray
        Discrete-time model ``x(k+1) = A x(k) + B u(k)``.
    h : float
        Sampling period [s].
    states, inputs : tuple of str
        Names in the order of ``A``'s rows and ``B``'s columns.
    Ac, Bc : ndarray
        Continuous-time linearization at the upright equilibrium ``x = 0, u = 0``.
    plant : LinearPlant or NonlinearPlant
        Plant for :func:`ddpp_opt.simulate.simulate` (nonlinear, except for printed models).
    model, preset : str
        The names passed to :func:`derive`.
    params : RobotParams or None
        The parameters (``None`` for printed reference models).
    F : ndarray or None
        The dissertation's gain for this preset (``u = F x``), reordered to ``states``: (2.10)
        for ``chapter2``, ``chapter2-fit`` and ``chapter2-printed``; ``blkdiag(F1, F2)`` of
        (3.35) for ``chapter3`` and ``chapter3-uncertain``; ``None`` otherwise.
    """

    A: np.ndarray
    B: np.ndarray
    h: float
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    Ac: np.ndarray
    Bc: np.ndarray
    plant: Any
    model: str = ""
    preset: str = ""
    params: RobotParams | None = None
    F: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        for name in ("A", "B", "Ac", "Bc", "F"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.array(arr, dtype=float)
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready ``{"A", "B", "h", "states", "inputs"}``."""
        return {"A": self.A.tolist(), "B": self.B.tolist(), "h": self.h,
                "states": list(self.states), "inputs": list(self.inputs)}


# (2.9)-(2.10) as printed, state order [theta_b, theta_m, dtheta_b, dtheta_m].
_A0 = [[1.0057, 0, 0.01, 0], [-0.0207, 1, -0.0001, 0.01],
       [1.1388, 0, 1.0057, 0.0007], [-4.1369, 0, -0.0207, 0.9954]]
_B0 = [[-0.0023], [0.0146], [-0.4577], [2.9109]]
_F0 = [[32.2761, 1.7605, 4.3148, 0.5209]]
_P2 = [1, 0, 3, 2]  # print order <-> (2.1) order (an involution)
# (3.35), states (3.25)
_F3 = [[1.5216, 124.181, 2.3915, 18.3089, 0, 0], [0, 0, 0, 0, -6.2764, -0.0646]]
# (3.31) as printed, with A1[3, 1] = 3.5399 (printed 3.5299, a typo; docs/mechanics.md)
_A1 = [[1, 0.1719, 0.0226, 0.0830], [0, 1.1722, 0.0113, 0.0944],
       [0, 3.5363, 0.1388, 1.0332], [0, 3.5399, 0.1386, 1.0336]]
_B1 = [0.0641, -0.0094, 0.7131, -0.1148]
_A2 = [[1, 0.0113], [0, 0.0001]]
_B2 = [0.0306, 0.3450]
# (3.32) as printed
_A1u = [[1, 0.1897, 0.0218, 0.0844], [0, 1.1900, 0.0115, 0.0947],
        [0, 3.9115, 0.1408, 1.0489], [0, 3.9151, 0.1407, 1.0492]]
_B1u = [0.0648, -0.0095, 0.7115, -0.1165]
_A2u = [[1, 0.0103], [0, 0.0001]]
_B2u = [0.0310, 0.3450]


_GAINS = {("robot-3d", "chapter3"): np.array(_F3, float),
          ("robot-3d", "chapter3-uncertain"): np.array(_F3, float),
          ("robot-2d", "chapter2"): np.array(_F0)[:, _P2],
          ("robot-2d", "chapter2-fit"): np.array(_F0)[:, _P2]}


def printed(name: str) -> dict[str, np.ndarray]:
    """The dissertation's printed matrices, in the print's own state order.

    Parameters
    ----------
    name : {"2.9", "3.31", "3.32"}
        ``"2.9"``: ``A0, B0, F0`` of (2.9)-(2.10), states ``[theta_b, theta_m, dtheta_b,
        dtheta_m]``. ``"3.31"`` / ``"3.32"``: ``A1, B1, A2, B2`` (with the corrected
        ``A1[3, 1] = 3.5399`` in (3.31)) and ``F1, F2`` of (3.35).

    Returns
    -------
    dict of str to ndarray
    """
    check_choice("name", name, ("2.9", "3.31", "3.32"))
    if name == "2.9":
        return {"A0": np.array(_A0), "B0": np.array(_B0), "F0": np.array(_F0)}
    A1, B1, A2, B2 = (_A1, _B1, _A2, _B2) if name == "3.31" else (_A1u, _B1u, _A2u, _B2u)
    return {"A1": np.array(A1, float), "B1": np.array(B1).reshape(4, 1),
            "A2": np.array(A2, float), "B2": np.array(B2).reshape(2, 1),
            "F1": np.array(_F3[0][:4]).reshape(1, 4), "F2": np.array(_F3[1][4:]).reshape(1, 2)}


def _printed_chapter2(h: float) -> DiscreteModel:
    from ..simulate import LinearPlant

    if abs(h - 0.01) > 1e-12:
        raise InvalidParameterError(f"h: the printed model (2.9) has h = 0.01, got {h}")
    A = np.array(_A0)[np.ix_(_P2, _P2)]
    B = np.array(_B0)[_P2]
    # continuous-time model recovered from the printed one: logm of the ZOH matrix (c2d)
    aug = np.block([[A, B], [np.zeros((1, 4)), np.ones((1, 1))]])
    L = np.real(scipy.linalg.logm(aug)) / h
    return DiscreteModel(A, B, h, STATES_2D, ("u",), L[:4, :4], L[:4, 4:],
                         LinearPlant(A, B, h), "robot-2d", "chapter2-printed", None,
                         np.array(_F0)[:, _P2])


def derive(model: str, preset: str, h: float) -> DiscreteModel:
    """Derive the discrete-time linear model of a robot preset at the upright equilibrium.

    The nonlinear model is built from energies and forces (:func:`robot_3d`,
    :func:`robot_2d`), linearized at ``x = 0, u = 0`` by CasADi differentiation and
    discretized by zero-order hold with period ``h``.

    Parameters
    ----------
    model : {"robot-3d", "robot-2d"}
    preset : str
        A key of ``PRESETS[model]``, or ``"chapter2-printed"`` for ``robot-2d`` (the printed
        (2.9)-(2.10) reordered to (2.1); ``h`` must be 0.01).
    h : float
        Sampling period [s], > 0.

    Returns
    -------
    DiscreteModel
        ``robot-3d``: 6 states (3.25), 2 inputs — the model (3.28)-(3.30). ``robot-2d``: 4
        states (2.1), 1 input.

    Raises
    ------
    InvalidParameterError
        Unknown model or preset (the valid names are listed), or ``h <= 0``.

    Examples
    --------
    >>> m = derive("robot-3d", "chapter3", 0.1)
    >>> round(float(max(abs(np.linalg.eigvals(m.A)))), 4)
    1.7838
    """
    check_choice("model", model, MODELS)
    valid = tuple(PRESETS[model]) + (_PRINTED if model == "robot-2d" else ())
    check_choice("preset", preset, valid)
    h = as_float("h", h, lo=0.0, lo_open=True)
    if preset in _PRINTED:
        return _printed_chapter2(h)
    from ..simulate import NonlinearPlant

    rm = build(model, preset)
    n, m = len(rm.states), len(rm.inputs)
    Ac, Bc = linearize(rm.f, np.zeros(n), np.zeros(m))
    A, B = c2d(Ac, Bc, h)
    F = _GAINS.get((model, preset))
    return DiscreteModel(A, B, h, rm.states, rm.inputs, Ac, Bc, NonlinearPlant(rm.f, h),
                         model, preset, rm.params, F)
