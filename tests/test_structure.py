"""The structure tests of the verdict (ddpp_opt/structure.py) and the battery's computation
delay and saturation (ddpp_opt/battery/cases.py): defects every model of the verdict shares."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm, logm
from scipy.special import chdtri

from ddpp_opt import Status, evidence, place
from ddpp_opt import battery as bt
from ddpp_opt.battery.cases import Condition, split_delay
from ddpp_opt.structure import misfit
from ddpp_opt.window_qr import WindowQR


def _case(plant: str, seed: int = 0, **levels: float) -> bt.Case:
    name = "+".join(f"{k}-{v:g}" for k, v in levels.items()) or "none"
    return bt.make_case(bt.make_plant(plant), Condition(name, **levels), seed)


def _misfit(case: bt.Case, offset: bool = False) -> str | None:
    X0, U0 = case.traj.window()
    wqr = WindowQR(X0, U0, case.traj.v)
    iv = evidence.fit_iv(X0, U0, case.traj.v, offset, wqr=wqr)
    return misfit(X0, U0, case.traj.v, iv, offset, wqr)


def test_split_delay_is_the_continuous_plant_with_a_late_input():
    """B1, B2 of an input applied 5 % of h late equal a fine RK4 integration of the continuous
    model (logm(A) / h) with the input switching at tau (hand-derived ZOH with delay)."""
    plant = bt.make_plant("batch-reactor")
    h, frac, n = plant.h, 0.05, plant.n
    Ac = np.real(logm(plant.A)) / h
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = Ac, np.eye(n)
    Bc = np.linalg.solve(expm(M * h)[:n, n:], plant.B)
    B1, B2 = split_delay(plant.A, plant.B, h, frac)
    rng = np.random.default_rng(0)
    x, u_prev, u = rng.standard_normal(n), rng.standard_normal(2), rng.standard_normal(2)

    def rk4(x: np.ndarray, w: np.ndarray, T: float, steps: int = 4000) -> np.ndarray:
        dt = T / steps
        for _ in range(steps):
            k1 = Ac @ x + Bc @ w
            k2 = Ac @ (x + dt / 2 * k1) + Bc @ w
            k3 = Ac @ (x + dt / 2 * k2) + Bc @ w
            k4 = Ac @ (x + dt * k3) + Bc @ w
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    fine = rk4(rk4(x, u_prev, frac * h), u, (1 - frac) * h)
    assert np.allclose(fine, plant.A @ x + B1 @ u + B2 @ u_prev, rtol=0, atol=1e-10)
    assert np.allclose(B1 + B2, plant.B, atol=1e-12)  # no delay: the ZOH input matrix


def test_sargan_statistic_is_n_r2_of_the_iv_residual_on_the_instruments():
    """ModelFit.overid from the window factor equals (N - 1) R^2 of the explicit 2SLS residual
    regressed on z(k) = [v(k); x(k-1); u(k-1)] (uncentred), per channel."""
    case = _case("random-6x2", meas=1e-2, delay=0.0)
    X0, U0, V0 = case.traj.x, case.traj.u, case.traj.v
    iv = evidence.fit_iv(X0, U0, V0, False, wqr=WindowQR(X0, U0, V0))
    k = np.arange(1, U0.shape[1])
    Phi = np.hstack([X0[:, k].T, U0[:, k].T])
    Z = np.hstack([V0[:, k].T, X0[:, k - 1].T, U0[:, k - 1].T])
    Y = X0[:, k + 1].T
    theta = np.linalg.lstsq(Z @ np.linalg.lstsq(Z, Phi, rcond=None)[0], Y, rcond=None)[0]
    E = Y - Phi @ theta
    PE = Z @ np.linalg.lstsq(Z, E, rcond=None)[0]
    J = k.size * np.sum(PE**2, axis=0) / np.sum(E**2, axis=0)
    assert np.allclose(iv.overid, J, rtol=1e-8)


def test_sargan_statistic_is_chi_square_under_the_model():
    """Under the model (process and measurement noise, 200 windows of a 2-state plant) the
    Sargan statistic of each channel exceeds its chi2(m) 5 % quantile in about 5 % of the
    windows: the test is calibrated (binomial 99.9 % band of 200 x 2 draws: 1.5 % - 10 %)."""
    rng = np.random.default_rng(0)
    A, B, F = np.array([[0.9, 0.2], [-0.1, 0.8]]), np.array([[0.0], [1.0]]), np.array([[0.1, -0.2]])
    N, hits = 300, 0
    for _ in range(200):
        x = np.zeros((2, N + 1))
        y = np.zeros((2, N + 1))
        v = rng.uniform(-1, 1, (1, N))
        u = np.zeros((1, N))
        for t in range(N):
            y[:, t] = x[:, t] + 0.02 * rng.standard_normal(2)
            u[:, t] = F @ y[:, t] + v[:, t]
            x[:, t + 1] = A @ x[:, t] + B @ u[:, t] + 0.01 * rng.standard_normal(2)
        y[:, N] = x[:, N] + 0.02 * rng.standard_normal(2)
        iv = evidence.fit_iv(y, u, v, False, wqr=WindowQR(y, u, v))
        hits += int(np.sum(iv.overid > chdtri(1, 0.05)))
    assert 0.015 <= hits / 400 <= 0.10


@pytest.mark.parametrize("plant,seed", [("batch-reactor", 0), ("three-mass-chain", 3),
                                        ("light-modes", 0)])
def test_a_computation_delay_is_not_vouched_for(plant, seed):
    """The hunt's reproducers: an input applied 2-5 % of h late gives ls / auto gains that miss
    a true pole by 0.12-0.28 (scored on the delayed plant) and were `optimal` (the verdict's
    models all lack the u(k-1) term); the Sargan test now makes them suspect."""
    case = _case(plant, seed, meas=1e-3, delay=0.02 if plant != "light-modes" else 0.05)
    assert "Sargan" in (_misfit(case) or "")
    for method in ("ls", "auto"):
        p = place(case.traj, case.poles, method=method)
        assert case.score(p.F)[0] > 0.1 or method == "auto"
        assert p.status is Status.SUSPECT and "computation delay" in p.message


@pytest.mark.parametrize("seed", [0, 5, 6])
def test_a_saturated_actuator_with_the_commanded_input_logged_is_not_vouched_for(seed):
    """The hunt battery's two-mass spring with inputs clipped at 1.5x their rms and the
    commanded input logged (its condition "sat-1.5+meas-1e-3"): ls misses a true pole by
    0.13-0.17 and was `optimal`; the Sargan test with the cubes of the excitation as
    instruments now flags it."""
    case = bt.make_case(bt.make_plant("two-mass-spring"),
                        Condition("sat-1.5+meas-1e-3", meas=1e-3, sat=1.5), seed)
    p = place(case.traj, case.poles, method="ls")
    assert case.score(p.F)[0] > 0.1
    assert p.status is Status.SUSPECT and "saturated actuator" in p.message


@pytest.mark.parametrize("plant", ["batch-reactor", "two-mass-spring", "scipy-mc-6x5",
                                   "three-tank"])
@pytest.mark.parametrize("levels", [{}, {"meas": 1e-2}, {"proc": 1e-3}, {"bias": 1e-2}])
def test_the_model_structure_holds_on_clean_data(plant, levels):
    """No misfit on windows that obey the model: noiseless (residuals at the rounding level),
    white measurement or process noise, a constant bias (with the offset)."""
    case = _case(plant, 1, **levels)
    assert _misfit(case, offset="bias" in levels) is None


def _noisy_loop(rng: np.random.Generator, N: int, binary: bool, meas: float):
    """A stable random 3-state, 2-input plant under feedback from noisy states, excitation
    +-1 (binary) or U(-1, 1), the excitation recorded."""
    from scipy.signal import place_poles

    r0 = np.random.default_rng(0)
    A = r0.standard_normal((3, 3))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B = r0.standard_normal((3, 2))
    F0 = -place_poles(A, B, [0.3, 0.4, 0.5]).gain_matrix
    v = np.sign(rng.standard_normal((2, N))) if binary else rng.uniform(-1, 1, (2, N))
    x, u = np.zeros((3, N + 1)), np.zeros((2, N))
    e = meas * rng.standard_normal((3, N + 1))
    for k in range(N):
        u[:, k] = F0 @ (x[:, k] + e[:, k]) + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    return x + e, u, v


def test_the_cubes_test_holds_its_level_under_measurement_noise():
    """Review of session 7: a RESET test on u^3 rejected good windows under measurement noise
    with a non-Gaussian excitation, more often the longer they were (8 of 8 at N = 20000 with a
    binary v). The cubes of the excitation are exogenous: with U(-1, 1) excitation, 7 %
    measurement noise and N = 2000, the statistic exceeds its chi2(4) 5 % quantile in 8 % of
    100 windows x 3 states (mean 4.26); with the binary excitation at N = 20000 (v^3 = v adds
    no instrument) nothing is found."""
    rng = np.random.default_rng(2)
    hits = 0
    for _ in range(100):
        x, u, v = _noisy_loop(rng, 2000, False, 0.15)
        fit = evidence.fit_iv(x, u, v, False, wqr=WindowQR(x, u, v), extra=("v3",))
        assert fit.overid_dof == 4
        hits += int(np.sum(fit.overid > chdtri(fit.overid_dof, 0.05)))
    assert 0.015 <= hits / 300 <= 0.10
    for _ in range(2):
        x, u, v = _noisy_loop(rng, 20000, True, 0.15)
        wqr = WindowQR(x, u, v)
        assert misfit(x, u, v, evidence.fit_iv(x, u, v, False, wqr=wqr), False, wqr) is None
