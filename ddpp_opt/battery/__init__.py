"""A battery of real-plant tests: plants x conditions x seeds x methods, scored on the TRUE plant.

Issue 11, deliverable 7. Every placement is judged against the true (A, B): the pole error is
the bottleneck distance (optimal pairing, :func:`ddpp_opt.metrics.eig_distance`) between
``eig(A + B F)`` and the target poles; a row is *bad* if the true closed loop is unstable
(spectral radius >= 1), its pole error exceeds ``bad_tol`` (0.1) or F is not finite, and *good*
if the pole error is at most ``good_tol`` (0.02). :func:`summarize` reports, per (plant,
condition, method), the median pole error and, over the labels the spec names, how often the
status is not ``"optimal"`` on bad rows (the verdict's hit rate) and on good rows (false alarms).

Plants (all discrete time; continuous models are discretized by ZOH with
:func:`scipy.signal.cont2discrete`):

``batch-reactor``
    The 4x2 batch reactor of Kautsky, Nichols and Van Dooren (1985), example 1,
    ``B = [[0, 0], [5.679, 0], [1.136, -3.146], [1.136, 0]]``, h = 0.1; open-loop unstable
    (1.99, 0.064).
``batch-reactor-15``
    The same with a window of only 15 samples.
``two-mass-spring``
    Two unit masses, spring k = 1, light damper c = 0.02 (zeta = c / sqrt(2) = 0.014 on the
    flexible mode), force on mass 1; states (x1, x2, v1, v2); rigid-body double integrator; h = 0.1.
``light-modes``
    Two lightly damped modes (w = 1 and 3 rad/s, zeta = 0.01), one input acting on both
    velocities; states (q1, dq1, q2, dq2); h = 0.1.
``cartpole-fast``
    Cart-pole linearized upright (cart 1 kg, point mass 0.1 kg at 0.5 m, g = 9.81), states
    (x, dx, theta, dtheta), force input, h = 0.02 (unstable pole at exp(4.6 h)).
``random-6x2``
    A seeded random 6x2 discrete plant, A scaled to spectral radius 1.05, h = 1.
``scipy-real``, ``scipy-car``, ``scipy-car-5``, ``scipy-tricky-b1``, ``scipy-mc-6x5``,
``scipy-big-11x10``
    The continuous systems of scipy's ``TestPlacePoles``: ``test_real`` (the batch reactor's A
    with B read row by row from the same eight numbers, which is not the KNV B; h = 0.1),
    ``test_complex`` (the 4x2 car model, h = 0.1; its 5x2 variant, h = 0.05; the 6x5 Monte
    Carlo case, eigenvalues up to 7e3, h = 2e-4; the 11x10 ``big_A``, h = 2e-4) and
    ``test_tricky_B`` (the batch reactor with the single input column ``[0, 0, 1, 5]``,
    h = 0.1).

The stress battery (``formulations/real-plants-stress.toml``, docs/stress-battery.md) adds
plants of other kinds (sources in :mod:`ddpp_opt.battery.plants`):

``dc-motor-servo``
    DC-motor position servo (CTMS parameters), states (theta, omega, i), h = 0.05; an
    integrator.
``three-mass-chain``
    Wall-anchored chain of three unit masses and springs, zeta 0.001-0.004, force on the free
    end; 6x1, h = 0.2, window 600.
``b747-longitudinal``
    Boeing 747 longitudinal model at cruise (Franklin, Powell & Emami-Naeini), states
    (u, w, q, theta) of very different scales, elevator input, h = 0.5.
``ball-beam``
    Ball and beam (CTMS), four integrators, h = 0.05.
``planar-quadrotor``
    Planar quadrotor at hover, three double integrators, 6x2, h = 0.01.
``three-tank``
    Coupled three-tank process (DTS200 layout), slow and well damped, 3x2, h = 5.
``maglev-fast``
    Magnetic levitation, open-loop unstable at 44 rad/s, h = 0.002.
``random-8x3``
    Seeded random 8x3 discrete plant, spectral radius 1.02.

Your own plant: a plant entry with the matrices ``A`` and ``B`` (lists of rows; any name) is
continuous-time and discretized by ZOH when it gives ``h``, discrete-time otherwise
(:func:`make_plant`; ``formulations/real-plants-unseen.toml`` declares twelve plants so).

Initial gain: discrete LQR with Q = I, R = I in the plant's own units,
``F0 = -K`` (:func:`scipy.linalg.solve_discrete_are` gives K for ``A - B K``).
Target poles: the LQR closed-loop poles with their magnitudes multiplied by ``shrink``
(default 0.9, angles kept), a stable self-conjugate set; real poles closer than 1e-3 (only
``scipy-big-11x10``: a triple pole) are spread 0.01 apart; they are passed to ``place`` in
MATLAB ``sort`` order (by magnitude; for m >= 2 the order changes the library's block-companion
realization and with it the noisy answers). A plant entry may give ``poles`` (used as given).

Conditions (levels relative to each state's rms over the window of the noiseless closed-loop
run with the same excitation): ``none``; ``meas-1e-3``, ``meas-1e-2`` (white measurement noise);
``proc-1e-3`` (white process noise added to x(k+1)); ``bias-1e-2`` (a constant sensor bias of
1e-2 rms per state, random sign, plus measurement noise 1e-4); ``units`` (noiseless, states
recorded in units S = diag(1e-6, 1, 1, 1e3, 1, ...); the true plant is then
(S A S^-1, S B), which has the same closed-loop poles for the same physical gain).

Simulation: x(0) = 0, ``u(k) = F0 y(k) + v(k)`` with y the MEASURED state (noise and bias
included), excitation ``v ~ U(-a, a)`` per input (a = 1 for every plant: the plants are linear
and all noise levels are relative, so a only sets the scale; state rms 0.007-1.8, input rms
0.5-1), ``burn_in`` = 100 samples dropped
before the window of N samples (default 240). The excitation is drawn from
``(seed, plant)`` and the noise from ``(seed, plant, condition)``, so every condition of one
seed sees the same excitation, and every row is reproducible from its seed.

The true noise level given to ``eiv`` (``noise_std = "true"`` in the spec) is the measurement
noise std per recorded channel; where the condition has no measurement noise it is the
process-noise std (the closest errors-in-variables reading); noiseless conditions get the
default (equal weights).
"""

from __future__ import annotations

from ..errors import DDPPError as DDPPError
from .cases import CONDITIONS as CONDITIONS
from .cases import Case as Case
from .cases import Condition as Condition
from .cases import evaluate_gain as evaluate_gain
from .cases import make_case as make_case
from .plants import _CATALOGUE as _CATALOGUE
from .plants import PLANTS as PLANTS
from .plants import Plant as Plant
from .plants import _spread as _spread
from .plants import c2d as c2d
from .plants import lqr_gain as lqr_gain
from .plants import make_plant as make_plant
from .report import json_safe as json_safe
from .report import markdown as markdown
from .report import summarize as summarize
from .report import write_rows as write_rows
from .run import _place_row as _place_row
from .run import main as main
from .run import run_battery as run_battery
from .spec import BatterySpec as BatterySpec
from .spec import MethodSpec as MethodSpec
from .spec import PlantEntry as PlantEntry
from .spec import load_spec as load_spec

__all__ = [
    "CONDITIONS",
    "PLANTS",
    "BatterySpec",
    "Case",
    "Condition",
    "MethodSpec",
    "Plant",
    "PlantEntry",
    "c2d",
    "evaluate_gain",
    "load_spec",
    "lqr_gain",
    "main",
    "make_case",
    "make_plant",
    "markdown",
    "run_battery",
    "summarize",
    "write_rows",
]
