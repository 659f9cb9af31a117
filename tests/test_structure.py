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
from ddpp_opt.structure import drift, misfit
from ddpp_opt.window_qr import WindowQR


def _case(plant: str, seed: int = 0, **levels: float) -> bt.Case:
    name = "+".join(f"{k}-{v:g}" for k, v in levels.items()) or "none"
    return bt.make_case(bt.make_plant(plant), Condition(name, **levels), seed)


def _misfit(case: bt.Case, offset: bool = False) -> str | None:
    X0, U0 = case.traj.window()
    wqr = WindowQR(X0, U0, case.traj.v)
    iv = evidence.fit_iv(X0, U0, case.traj.v, offset, wqr=wqr)
    return misfit(X0, U0, case.traj.v, iv, offset, wqr)


def _drift(case: bt.Case, offset: bool = False) -> str | None:
    X0, U0 = case.traj.window()
    return drift(X0, U0, offset, WindowQR(X0, U0, case.traj.v))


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
    rng, hits = np.random.default_rng(0), 0
    for _ in range(200):
        y, u, v = _two_state_window(rng, 0.02)
        iv = evidence.fit_iv(y, u, v, False, wqr=WindowQR(y, u, v))
        hits += int(np.sum(iv.overid > chdtri(1, 0.05)))
    assert 0.015 <= hits / 400 <= 0.10


def _two_state_window(rng: np.random.Generator, meas: float, N: int = 300):
    """A stable 2-state, 1-input loop under feedback from the measured state, excitation
    U(-1, 1), process noise 0.01 and measurement noise ``meas``: ``(y, u, v)``."""
    A, B, F = np.array([[0.9, 0.2], [-0.1, 0.8]]), np.array([[0.0], [1.0]]), np.array([[0.1, -0.2]])
    x, y = np.zeros((2, N + 1)), np.zeros((2, N + 1))
    v, u = rng.uniform(-1, 1, (1, N)), np.zeros((1, N))
    for t in range(N):
        y[:, t] = x[:, t] + meas * rng.standard_normal(2)
        u[:, t] = F @ y[:, t] + v[:, t]
        x[:, t + 1] = A @ x[:, t] + B @ u[:, t] + 0.01 * rng.standard_normal(2)
    y[:, N] = x[:, N] + meas * rng.standard_normal(2)
    return y, u, v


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
    """No misfit and no drift on windows that obey the model: noiseless (residuals at the
    rounding level), white measurement or process noise, a constant bias (with the offset;
    without it a constant is not a drift: that is evidence.offset_test's)."""
    case = _case(plant, 1, **levels)
    assert _misfit(case, offset="bias" in levels) is None
    assert _drift(case, offset="bias" in levels) is None
    assert _drift(case, offset=False) is None


@pytest.mark.parametrize("meas,lo,hi", [(0.0, 0.015, 0.10), (0.02, 0.0, 0.05)])
def test_the_drift_test_holds_its_level_under_the_model(meas, lo, hi):
    """The drift test (the Wald statistic of the trend d of the LS model with a constant) under
    the model, 400 windows of the 2-state loop of the calibration test above. With process
    noise alone (a white residual) it exceeds its chi2(n) 5 % quantile in about 5 % of the
    windows (binomial 99.9 % band of 400 draws: 1.5 % - 10 %). With measurement noise the
    residual is MA(1), ``w(k) + eps(k+1) - A eps(k)``, whose long-run variance (what a smooth
    regressor sees) is below its variance: the test is conservative there, never above its
    level."""
    rng, hits = np.random.default_rng(1), 0
    for _ in range(400):
        y, u, _ = _two_state_window(rng, meas)
        hits += int(drift(y, u, True, None, level=0.05) is not None)
    assert lo <= hits / 400 <= hi


def test_a_drifting_sensor_is_a_trend_of_the_model():
    """A sensor bias drifting linearly, noiseless: y = x + b0 + r k gives exactly
    y(k+1) = A y + B u + c + d k / N with d = (I - A) r N (hand-derived; module docstring of
    ddpp_opt.structure), which evidence.fit_ls with offset=2 recovers; the drift test finds it
    where the constant alone (offset_test's model) cannot account for it."""
    case = _case("two-mass-spring", 0, drift=0.1)
    X0, U0 = case.traj.window()
    r = np.diff(X0 - case.traj.x_true, axis=1)[:, 0]  # the drift per sample
    fit = evidence.fit_ls(X0, U0, 2)
    N = U0.shape[1]
    assert np.allclose(fit.A, case.A, rtol=0, atol=1e-8)
    assert np.allclose(fit.B, case.B, rtol=0, atol=1e-8)
    assert np.allclose(fit.d, (np.eye(case.A.shape[0]) - case.A) @ r * N, rtol=1e-6, atol=1e-12)
    assert "a trend d k / N" in (_drift(case) or "")
    assert _drift(_case("two-mass-spring", 0, bias=0.1), offset=False) is None


def test_the_drift_and_offset_tests_do_not_depend_on_units():
    """Review of session 12: one rounding floor for every channel, from the largest, swamped a
    small channel's residual variance, so the drift statistic of a window with a small ramp
    fell below its limit with the states in units diag(1e-9, 1, 1e6) (16.0 against 20.9 in
    unit units) and the offset test moved the same way. Each channel's own floor keeps both
    statistics equal in any units."""
    from problems import random_closed_loop

    _, _, _, traj = random_closed_loop(3, 1, seed=3, K=2000, noise=1e-6)
    x = traj.x + 1.33e-7 * np.arange(traj.x.shape[1]) / traj.x.shape[1]
    stats = []
    for units in ([1.0, 1.0, 1.0], [1e-6, 1.0, 1e3], [1e-9, 1.0, 1e6]):
        xs = x * np.array(units)[:, None]
        msg = drift(xs, traj.u, True, None, level=1 - 1e-9) or ""  # the statistic, always
        stats.append((float(msg.split("statistic ")[1].split(" ")[0]),
                      evidence.offset_test(xs, traj.u)[1]))
    assert stats[0][0] > 16.3 and drift(x, traj.u, True, None) is not None
    np.testing.assert_allclose(stats, [stats[0]] * 3, rtol=1e-2)


@pytest.mark.parametrize("seed,method", [(2, "two-step"), (4, "two-step"), (4, "auto")])
def test_a_drifting_sensor_is_judged_on_models_with_the_trend(seed, method):
    """The sensor battery's reproducers (formulations/real-plants-sensors.toml, condition
    drift-3e-1: meas 1e-3, a bias drifting to 0.3 of the rms): on the three-mass chain these
    gains, fitted with a constant only (``offset=True``), miss a true pole by 0.12-0.14 and
    were `optimal`, judged on models with a constant (0.000034 +-0.068). Judged on models with
    the trend they are suspect; with a drift of 0.03 (drift-3e-2) the gain is good and still
    vouched for. The default ``offset="auto"`` fits the trend (session 13): good gains
    (true pole error 2e-4 - 1.7e-3), vouched for."""
    plant = bt.make_plant("three-mass-chain")
    case = bt.make_case(plant, Condition("drift-3e-1", meas=1e-3, drift=0.3), seed)
    p = place(case.traj, case.poles, method=method, offset=True)
    assert case.score(p.F)[0] > 0.1
    assert p.status is Status.SUSPECT and "the window drifts" in p.message
    p = place(case.traj, case.poles, method=method)
    assert p.offset == "trend" and case.score(p.F)[0] < 0.005 and p.status is Status.OPTIMAL
    mild = bt.make_case(plant, Condition("drift-3e-2", meas=1e-3, drift=0.03), seed)
    p = place(mild.traj, mild.poles, method=method, offset=True)
    assert mild.score(p.F)[0] < 0.02
    assert p.status is Status.OPTIMAL and "the window drifts" in p.message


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
