"""ddpp_opt.online: Algorithm 1 and its variants, the closed loop on the robot, the CLI."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from problems import spread_poles

from ddpp_opt import metrics
from ddpp_opt.cli import main
from ddpp_opt.data import Trajectory
from ddpp_opt.errors import DimensionError, InvalidParameterError, SpecError
from ddpp_opt.identity import kron_system, recover
from ddpp_opt.online import (
    HOLD_REASONS,
    VARIANTS,
    OnlineEstimator,
    ideal_gain,
    measurement_noise,
    parse_spec,
    run_online,
    tracking_errors,
)
from ddpp_opt.prefilter import apply_prefilter
from ddpp_opt.simulate import LinearPlant, simulate
from ddpp_opt.target import Target

POLES = [0.8, 0.9, 0.9 + 0.05j, 0.9 - 0.05j]  # (2.11)
X0_6DEG = [0.0, np.deg2rad(6.0), 0.0, 0.0]  # section 4.3


def plant(n=4, m=1, seed=0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    return A, rng.standard_normal((n, m)), rng


def feed(est, A, B, rng, steps, noise=0.0, F=None, x0=None, u0=None):
    """Drive a linear plant under the estimator's gain (or a fixed F); returns x_meas, u."""
    n, m = B.shape
    x = rng.standard_normal(n) if x0 is None else np.array(x0, float)
    xs, us, u = [], [], u0
    for _ in range(steps):
        xm = x + noise * rng.standard_normal(n)
        step = est.update(xm, u)
        u = (step.F if F is None else F) @ xm + rng.uniform(-1, 1, m)
        xs.append(xm)
        us.append(u)
        x = A @ x + B @ u
    return np.array(xs).T, np.array(us).T


def stable_gain(A, B, seed):
    from scipy.signal import place_poles

    return -place_poles(A, B, spread_poles(np.random.default_rng(seed), A.shape[0]) * 0.6
                        ).gain_matrix


# ------------------------------------------------------------------ Algorithm 1 (4.1)-(4.3)
def test_algorithm1_equals_the_offline_square_solve_on_the_same_window():
    """(4.2): F(k) = [0 I] X^-1 U for the window x(k-N..k), u(k-N..k-1), N = n + m."""
    A, B, rng = plant()
    target = Target.from_poles(POLES)
    est = OnlineEstimator(target, "algorithm1")
    F_fixed = stable_gain(A, B, 0)
    xs, us = feed(est, A, B, rng, 40, noise=1e-3, F=F_fixed)  # noisy: not the exact model
    N = 5
    X0, U0 = xs[:, -N - 1:], us[:, -N - 1:-1]  # x(k-N..k), u(k-N..k-1) with k = 39
    X, U = kron_system(X0[:, 1:], X0[:, :-1], U0, target.Ad, target.Bd)
    assert X.shape == (20, 20)  # square for N = n + m
    eta = np.linalg.solve(X, U)
    _, F, A_, B_, _ = recover(eta, target)
    assert np.allclose(est.F, F, rtol=1e-8, atol=1e-10)
    assert np.allclose(est.A, A_, rtol=1e-6, atol=1e-8) and np.allclose(est.B, B_, rtol=1e-8)
    assert np.allclose(est.F, eta[16:][None], rtol=1e-8)  # (4.2): the last n entries of eta
    traj = Trajectory(X0, U0)
    p = place(traj, target)  # the library's offline LS on the same (square) window
    assert np.allclose(p.F, est.F, rtol=1e-6)


def test_first_update_at_k_equal_n_plus_m_and_exact_recovery_noiseless():
    """F(k) = F(0) = 0 while the window is incomplete (k < n + m; the dissertation's "until
    k = 4, X is singular"), then the exact gain and model from noiseless data."""
    A, B, rng = plant(seed=1)
    est = OnlineEstimator(POLES, "algorithm1")
    steps = []
    x, u = rng.standard_normal(4), None
    for _ in range(12):
        s = est.update(x, u)
        steps.append(s)
        u = s.F @ x + rng.uniform(-1, 1, 1)
        x = A @ x + B @ u
    assert est.first_update_k == 5
    assert all(np.array_equal(s.F, np.zeros((1, 4))) for s in steps[:5])
    assert [s.reason for s in steps[:5]] == ["warmup"] * 5
    assert steps[5].status == "updated" and steps[5].accepted and steps[5].cond > 1
    assert est.hold_counts["warmup"] == 5 and est.updates == 7
    assert np.allclose(est.A, A, atol=1e-8) and np.allclose(est.B, B, atol=1e-10)
    assert metrics.pole_error(A, B, est.F, POLES, pairing="optimal") < 1e-8


def test_singular_window_is_held_and_counted():
    """(4.3): with no excitation and a resting plant X = 0 is singular: nothing is solved."""
    est = OnlineEstimator(POLES, "algorithm1", F_init=[[1.0, 2.0, 3.0, 4.0]])
    u = None
    for _ in range(10):
        s = est.update(np.zeros(4), u)
        u = np.zeros(1)
    assert s.reason == "singular" and s.status == "held" and not s.accepted
    assert np.isinf(s.cond)
    assert est.hold_counts["singular"] == 5 and est.updates == 0
    assert np.array_equal(s.F, [[1.0, 2.0, 3.0, 4.0]])  # the initial gain is held


def test_rank_one_excitation_window_is_not_nonsingular():
    """A window whose states lie on a line fails (4.1): held as singular or ill-conditioned,
    never solved (the floating-point reading of rank(X) == nN)."""
    est = OnlineEstimator(POLES, "algorithm1")
    d = np.array([1.0, -2.0, 0.5, 3.0])
    u = None
    for k in range(12):
        s = est.update((0.9 ** k) * d, u)
        u = np.array([0.1])
    assert s.reason in ("singular", "ill_conditioned") and est.updates == 0


# ------------------------------------------------------------------ the other variants
@pytest.mark.parametrize("variant,prefilter", [(v, M) for v in VARIANTS for M in (None, 3)
                                               if v != "algorithm1" or M is None])
def test_exact_recovery_on_noiseless_linear_data(variant, prefilter):
    A, B, rng = plant(seed=2)
    poles = [0.2, 0.5, 0.6, 0.7]
    opts = {} if prefilter is None else {"prefilter": prefilter}
    if variant.startswith("window"):
        opts["window"] = 30
    est = OnlineEstimator(poles, variant, **opts)
    feed(est, A, B, rng, 80)
    assert est.first_update_k == 5 + (prefilter or 1) - 1
    assert np.allclose(est.A, A, atol=1e-7) and np.allclose(est.B, B, atol=1e-9)
    assert metrics.pole_error(A, B, est.F, poles, pairing="optimal") < 1e-7


def _window_system(xs, us, N, target, M=None):
    X0, U0 = xs[:, -N - 1 - (M or 1) + 1:], us[:, -N - (M or 1):-1]
    Y1, Y0 = X0[:, 1:], X0[:, :-1]
    if M:
        Y1, Y0, U0 = (apply_prefilter(a, M) for a in (Y1, Y0, U0))  # (3.13)
    return kron_system(Y1, Y0, U0, target.Ad, target.Bd)


@pytest.mark.parametrize("M", [None, 4])
@pytest.mark.parametrize("noise,tls_rtol", [(1e-3, 1e-7), (1e-2, 1e-4)])
def test_window_ls_and_tls_equal_offline_solves_on_the_same_window(M, noise, tls_rtol):
    """LS is exact; TLS (warm-started inverse iteration) equals the SVD solution (3.7)-(3.8),
    to 1e-7 when s_{p+1}/s_p is small; the noisiest prefiltered case (ratio near 1, three
    iterations per sample at most) tracks it to 1e-4."""
    A, B, rng = plant(seed=3)
    target = Target.from_poles([0.3, 0.5, 0.6, 0.7])
    F = stable_gain(A, B, 3)
    N = 40
    ls = OnlineEstimator(target, "window-ls", window=N, prefilter=M, check="none")
    tls = OnlineEstimator(target, "window-tls", window=N, prefilter=M, check="none")
    xs, us = feed(ls, A, B, rng, 120, noise=noise, F=F)
    u = None
    for k in range(xs.shape[1]):  # the same data through the TLS estimator
        tls.update(xs[:, k], u)
        u = us[:, k]
    X, U = _window_system(xs, us, N, target, M)
    eta_ls = np.linalg.lstsq(X, U, rcond=None)[0]
    Vt = np.linalg.svd(np.column_stack([X, U]))[2]
    eta_tls = -Vt[-1, :-1] / Vt[-1, -1]  # (3.7)-(3.8)
    assert np.allclose(ls.F, eta_ls[16:][None], rtol=1e-7)
    assert np.allclose(tls.F, eta_tls[16:][None], rtol=tls_rtol)
    assert not np.allclose(ls.F, tls.F, rtol=10 * tls_rtol)  # noisy data: they differ


def test_forgetting_ls_equals_exponentially_weighted_least_squares():
    A, B, rng = plant(seed=4)
    target = Target.from_poles([0.3, 0.5, 0.6, 0.7])
    lam = 0.9
    est = OnlineEstimator(target, "forgetting-ls", forgetting=lam, check="none")
    xs, us = feed(est, A, B, rng, 60, noise=1e-2, F=stable_gain(A, B, 4))
    K = us.shape[1] - 1  # transitions j = 0 ... K-1 (the last input is not yet used)
    X, U = kron_system(xs[:, 1:K + 1], xs[:, :K], us[:, :K], target.Ad, target.Bd)
    w = np.tile(np.sqrt(lam ** np.arange(K - 1, -1, -1.0)), 4)  # rows (i, j), weight by age
    eta = np.linalg.lstsq(X * w[:, None], U * w, rcond=None)[0]
    assert np.allclose(est.F, eta[16:][None], rtol=1e-7)


# ------------------------------------------------------------------ safeguards
def test_dropped_sample_is_held_predicted_and_counted():
    A, B, rng = plant(seed=5)
    est = OnlineEstimator([0.3, 0.5, 0.6, 0.7], "window-ls", window=20)
    feed(est, A, B, rng, 40)
    F_before, x_prev = est.F, est._x_prev
    u = np.array([0.3])
    s = est.update(np.array([np.nan, 1.0, 2.0, 3.0]), u)
    assert s.reason == "nonfinite" and s.held and s.F is F_before
    assert np.allclose(s.x, A @ x_prev + B @ u, atol=1e-8)  # the model's prediction is fed back
    s2 = est.update(A @ s.x + B @ u, u)  # the next transition starts at the dropped sample
    assert s2.reason == "nonfinite" and est.hold_counts["nonfinite"] == 2
    s3 = est.update(A @ s2.x + B @ u, u)
    assert s3.accepted and np.isfinite(s3.F).all()


def test_given_initial_model_predicts_dropped_samples_before_the_first_update():
    A, B, _ = plant(seed=12)
    est = OnlineEstimator([0.3, 0.5, 0.6, 0.7], "window-ls", A_init=A, B_init=B)
    x0, u = np.array([1.0, 0.0, -1.0, 0.5]), np.array([0.2])
    est.update(x0)
    s = est.update(np.full(4, np.nan), u)
    assert s.reason == "nonfinite" and np.allclose(s.x, A @ x0 + B @ u)
    assert np.array_equal(s.F, np.zeros((1, 4)))


def test_destabilizing_gain_is_held_by_the_check_on_the_previous_model():
    """Data of another plant (B with the sign flipped) give gains that destabilize the accepted
    model: check="previous" holds them (counted as unstable); check="none" takes them."""
    A, B, _ = plant(seed=6)
    poles = [0.3, 0.5, 0.6, 0.7]
    F2 = stable_gain(A, -B, 6)
    for check in ("previous", "none"):
        est = OnlineEstimator(poles, "window-ls", window=10, check=check, gate=None)
        r = np.random.default_rng(0)
        xs, us = feed(est, A, B, r, 30)
        F1 = est.F
        assert metrics.pole_error(A, B, F1, poles, pairing="optimal") < 1e-8
        feed(est, A, -B, r, 40, F=F2, x0=A @ xs[:, -1] + B @ us[:, -1], u0=us[:, -1])
        if check == "previous":
            assert est.hold_counts["unstable"] >= 30  # (a few windows mixing both plants pass)
            assert metrics.pole_error(A, -B, est.F, poles, pairing="optimal") > 1e-2
        else:
            assert est.hold_counts["unstable"] == 0
            assert metrics.pole_error(A, -B, est.F, poles, pairing="optimal") < 1e-8


def test_innovation_gate_rejects_a_burst_and_recovers():
    """A 30-sample burst of 1000 x the noise is gated out: the last good gain is held through
    it and, once the window has refilled, the estimate is that of the run without the burst."""
    finals = []
    for burst in (True, False):
        A, B, rng = plant(seed=8)
        est = OnlineEstimator([0.3, 0.5, 0.6, 0.7], "window-tls", window=50)
        F = stable_gain(A, B, 8)
        x, u, Fs = rng.standard_normal(4), None, []
        for k in range(400):
            noise = 1e-1 if burst and 200 <= k < 230 else 1e-4
            xm = x + noise * rng.standard_normal(4)
            s = est.update(xm, u)
            Fs.append(s.F)
            u = F @ xm + rng.uniform(-1, 1, 1)
            x = A @ x + B @ u
        if burst:
            assert est.hold_counts["outlier"] >= 30
            assert all(Fk is Fs[199] for Fk in Fs[200:230])  # the last good gain is held
            assert Fs[-1] is not Fs[199]  # updates resume after the burst
        else:
            assert est.hold_counts["outlier"] == 0  # no false alarms
        finals.append(Fs[-1])
    assert np.allclose(finals[0], finals[1], rtol=1e-6)


def test_online_step_is_frozen_and_read_only():
    est = OnlineEstimator(POLES, "algorithm1")
    s = est.update(np.zeros(4))
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.F = np.ones((1, 4))  # type: ignore[misc]
    with pytest.raises(ValueError):
        s.F[0, 0] = 1.0
    assert set(est.hold_counts) == set(HOLD_REASONS)


@pytest.mark.parametrize("kwargs,exc,match", [
    ({"variant": "rls"}, InvalidParameterError, "variant: unknown value 'rls'"),
    ({"variant": "algorithm1", "window": 10}, InvalidParameterError, "window: not an option"),
    ({"variant": "forgetting-ls", "window": 10}, InvalidParameterError, "window: not an option"),
    ({"variant": "window-ls", "forgetting": 0.9}, InvalidParameterError, "forgetting: not an"),
    ({"variant": "window-ls", "window": 3}, InvalidParameterError, "window: expected an integer"),
    ({"variant": "forgetting-tls", "forgetting": 1.5}, InvalidParameterError, "forgetting:"),
    ({"variant": "window-tls", "check": "maybe"}, InvalidParameterError, "check: unknown"),
    ({"variant": "window-tls", "rho_max": 0}, InvalidParameterError, "rho_max"),
    ({"variant": "window-tls", "gate": 0.5}, InvalidParameterError, "gate"),
    ({"variant": "algorithm1", "F_init": np.zeros((2, 4))}, DimensionError, "F_init"),
    ({"variant": "algorithm1", "cond_max": "big"}, InvalidParameterError, "cond_max"),
])
def test_constructor_errors_name_the_argument(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        OnlineEstimator(POLES, **kwargs)


def test_target_and_update_errors():
    with pytest.raises(InvalidParameterError, match="target: the identity has a"):
        OnlineEstimator([0.1, 0.2, 0.3], m=2)  # n = 3, m = 2: unequal indices
    with pytest.raises(InvalidParameterError, match="target"):
        OnlineEstimator([0.1, 0.2 + 0.1j])  # not self-conjugate
    est = OnlineEstimator(POLES)
    with pytest.raises(DimensionError, match="x: expected 4 entries"):
        est.update(np.zeros(3))
    est.update(np.zeros(4))
    with pytest.raises(DimensionError, match="u_prev: expected the input"):
        est.update(np.zeros(4))
    with pytest.raises(DimensionError, match="u_prev: expected 1 entries"):
        est.update(np.zeros(4), np.zeros(2))


def test_multi_input_with_equal_indices_is_supported():
    rng = np.random.default_rng(9)
    A = rng.standard_normal((4, 4)) / 2
    B = rng.standard_normal((4, 2))
    poles = [0.2, 0.4, 0.5, 0.7]
    est = OnlineEstimator(poles, "algorithm1", m=2)
    x, u = rng.standard_normal(4), None
    for _ in range(12):
        s = est.update(x, u)
        u = s.F @ x + rng.uniform(-1, 1, 2)
        x = A @ x + B @ u
    assert est.first_update_k == 6
    assert metrics.pole_error(A, B, est.F, poles, pairing="optimal") < 1e-8


# ------------------------------------------------------------------ noise, driver, metrics
def test_measurement_noise_is_seeded_with_dropouts_and_burst():
    a = measurement_noise(4, 2000, [1e-3, 1e-3, 0, 0], dropout=0.01, burst=(100, 150, 1.0),
                          rng=3)
    b = measurement_noise(4, 2000, [1e-3, 1e-3, 0, 0], dropout=0.01, burst=(100, 150, 1.0),
                          rng=np.random.default_rng(3))
    assert np.array_equal(a, b, equal_nan=True) and a.shape == (4, 2001)
    drop = np.isnan(a).all(axis=0)
    assert 5 <= drop.sum() <= 40 and not drop[0]
    ok = ~drop
    assert np.all(a[2:, ok] == 0)  # noise only where std > 0, the burst too
    assert np.nanstd(a[0, 100:150]) > 0.5 and np.nanstd(a[0, 200:]) < 2e-3
    with pytest.raises(InvalidParameterError, match="std: expected values >= 0"):
        measurement_noise(2, 10, [-1, 0])
    with pytest.raises(DimensionError, match="std: expected 1 or 4"):
        measurement_noise(4, 10, [1, 0])
    with pytest.raises(InvalidParameterError, match="dropout"):
        measurement_noise(4, 10, 0.1, dropout=2.0)


def test_fixed_gain_run_equals_simulate():
    A, B, rng = plant(seed=10)
    F = stable_gain(A, B, 10)
    v = rng.uniform(-1, 1, (1, 50))
    x0 = rng.standard_normal(4)
    run = run_online(LinearPlant(A, B), None, v, x0, F=F)
    ref = simulate(LinearPlant(A, B), F, v, x0)
    assert np.allclose(run.x, ref.x_true) and np.allclose(run.u, ref.u)
    with pytest.raises(InvalidParameterError, match="estimator"):
        run_online(LinearPlant(A, B), "algorithm1", v, x0)
    with pytest.raises(DimensionError, match="noise"):
        run_online(LinearPlant(A, B), None, v, x0, noise=np.zeros((4, 50)))


def test_tracking_errors_agree_with_the_metrics_module():
    A, B, rng = plant(seed=11)
    est = OnlineEstimator(POLES, "window-tls", window=20)
    v = rng.uniform(-1, 1, (1, 60))
    run = run_online(LinearPlant(A, B), est, v, rng.standard_normal(4),
                     noise=measurement_noise(4, 60, 1e-3, rng=1))
    F0 = ideal_gain(A, B, POLES)
    err = tracking_errors(run, A, B, F0, POLES)
    for k in (10, 30, 59):
        assert err["dA"][k] == pytest.approx(metrics.model_error(run.A[:, :, k], A))  # (2.18)
        assert err["dB"][k] == pytest.approx(metrics.model_error(run.B[:, :, k], B))
        assert err["dlambda"][k] == pytest.approx(
            metrics.pole_error(A, B, run.F[:, :, k], POLES))
        assert err["rho"][k] == pytest.approx(metrics.spectral_radius(A + B @ run.F[:, :, k]))
        assert err["F_err"][k] == pytest.approx(np.linalg.norm(run.F[:, :, k] - F0, 2))
    assert metrics.pole_error(A, B, F0, POLES) < 1e-8  # F0 = -K of scipy's place_poles


# ------------------------------------------------------------------ the robot (chapter 4)
@pytest.fixture(scope="module")
def robot():
    from ddpp_opt.mechanics import derive

    return derive("robot-2d", "chapter2-fit", 0.01)


def chapter4_run(robot, variant, sigma, seed=1, dropout=0.0, burst=None, **options):
    """Section 4.3: N = 5, v ~ U(-0.05, 0.05), x(0) = 6 deg tilt, F(0) = A(0) = B(0) = 0,
    poles (2.11), 20 s; noise on the measured angles. Returns (run, ideal run, errors)."""
    gen = np.random.default_rng(seed)
    g_v, g_n = gen.spawn(2)
    v = g_v.uniform(-0.05, 0.05, (1, 2000))
    eps = measurement_noise(4, 2000, [sigma, sigma, 0, 0], dropout=dropout, burst=burst,
                            rng=g_n)
    F0 = ideal_gain(robot.A, robot.B, POLES)
    run = run_online(robot.plant, OnlineEstimator(POLES, variant, **options), v, X0_6DEG,
                     noise=eps, x_max=1e3)
    ideal = run_online(robot.plant, None, v, X0_6DEG, noise=eps, F=F0, x_max=1e3)
    return run, ideal, tracking_errors(run, robot.A, robot.B, F0, POLES), F0


def assert_stabilized(run, ideal, err, F0, F_tol):
    rms = [np.sqrt(np.mean(np.sum(r.x[:, -500:] ** 2, axis=0))) for r in (run, ideal)]
    assert run.diverged_k is None and run.steps == 2000
    assert np.rad2deg(np.abs(run.x[1]).max()) < 6 + 5  # a few degrees over the initial 6
    assert err["rho"][100:].max() < 1  # rho(A_lin + B_lin F(k)) from 1 s on (2.21)
    assert rms[0] <= 2 * rms[1]
    assert err["F_err"][-1] / np.linalg.norm(F0, 2) <= F_tol
    assert np.isfinite(run.F).all() and np.isfinite(run.u).all()


def test_chapter4_algorithm1_noiseless_stabilizes_and_converges(robot):
    run, ideal, err, F0 = chapter4_run(robot, "algorithm1", 0.0)
    assert run.first_update_k == 5 and not run.F[:, :, :5].any()  # F(k) = 0 until k = 5
    assert_stabilized(run, ideal, err, F0, 1e-2)
    assert err["dA"][-1] < 1e-2 * err["dA"][50] and err["dlambda"][-1] < 1e-3  # Fig. 4.3


def test_chapter4_recommended_variant_with_noise(robot):
    run, ideal, err, F0 = chapter4_run(robot, "window-tls", 0.4e-6)
    assert run.first_update_k == 5
    assert_stabilized(run, ideal, err, F0, 0.1)
    assert np.median(err["dlambda"][1000:]) < 0.2  # Fig. 4.5: converged pole errors


def test_chapter4_algorithm1_with_noise_gives_destabilizing_gains(robot):
    """The honest baseline: the square window is conditioned ~1e7 at h = 0.01, and noise of
    0.4e-6 on the angles gives gains that destabilize the linearization (a fix would show)."""
    run, _, err, _ = chapter4_run(robot, "algorithm1", 0.4e-6)
    assert np.nanmedian(run.cond[run.accepted]) > 1e6
    assert err["rho"][100:].max() > 1
    assert np.isfinite(run.F).all() and np.isfinite(run.u).all()


def test_chapter4_dropouts_hold_and_recover(robot):
    run, ideal, err, F0 = chapter4_run(robot, "window-tls", 0.4e-6, dropout=0.01)
    assert run.hold_counts["nonfinite"] >= 20
    assert np.isnan(run.x_meas).any() and np.isfinite(run.u).all()
    for k in np.flatnonzero(np.isnan(run.x_meas[0, :-1]))[:5]:
        assert not run.accepted[k] and np.array_equal(run.F[:, :, k], run.F[:, :, k - 1])
    assert_stabilized(run, ideal, err, F0, 0.1)


def test_chapter4_sensor_burst_holds_the_last_good_gain_and_recovers(robot):
    run, ideal, err, F0 = chapter4_run(robot, "window-tls", 0.4e-6, burst=(1000, 1050, 1e-4))
    assert run.hold_counts["outlier"] >= 45
    assert not run.accepted[1000:1050].any()
    assert np.array_equal(run.F[:, :, 1049], run.F[:, :, 999])  # held through the burst
    assert run.accepted[1100:].mean() > 0.9  # updates resume
    assert_stabilized(run, ideal, err, F0, 0.1)


# ------------------------------------------------------------------ spec and CLI
SPEC = """
title = "mini"
[plant]
model = "robot-2d"
preset = "chapter2-fit"
h = 0.01
[experiment]
duration = 3.0
x0 = [0.0, 0.1, 0.0, 0.0]
poles = [0.8, 0.9, [0.9, 0.05], [0.9, -0.05]]
excitation = { low = -0.05, high = 0.05 }
noise_states = ["theta_m", "theta_b"]
seed = 2
last = 1.0
[[run]]
label = "a1"
variant = "algorithm1"
[[run]]
label = "tls"
variant = "window-tls"
noise_std = 0.4e-6
options = { window = 100 }
"""


def test_cli_online_json_and_figures(tmp_path, capsys):
    path = tmp_path / "spec.toml"
    path.write_text(SPEC)
    assert main(["online", str(path), "--json", "--out", str(tmp_path / "out")]) == 0
    d = json.loads(capsys.readouterr().out)  # exactly one JSON object
    assert [r["label"] for r in d["runs"]] == ["a1", "tls"]
    r = d["runs"][0]
    for key in ("label", "variant", "noise_std", "steps", "first_update_k", "max_tilt_deg",
                "state_rms_last", "state_rms_ideal_last", "rho_true_max_settled",
                "final_F_rel_error", "nonfinite", "held", "final"):
        assert key in r
    assert r["variant"] == "algorithm1" and r["steps"] == 300 and r["first_update_k"] == 5
    assert r["nonfinite"] == 0 and set(r["final"]) == {"dA", "dB", "dlambda"}
    assert set(r["held"]) == set(HOLD_REASONS) and r["rho_true_max_settled"] < 1
    assert len(d["files"]) == 4 and all((tmp_path / "out" / f.split("/")[-1]).exists()
                                         for f in d["files"])
    assert main(["online", str(path), "--no-figures", "--out", str(tmp_path / "o2")]) == 0
    assert "first k" in capsys.readouterr().out


@pytest.mark.parametrize("edit,match", [
    (("[[run]]\nlabel = \"a1\"\nvariant = \"algorithm1\"", "[[run]]\nvariant = \"alg\""),
     "run[0].variant: unknown variant 'alg'"),
    (("options = { window = 100 }", "options = { window = 2 }"), "run[1].options: window"),
    (("options = { window = 100 }", "options = { forgetting = 0.9 }"),
     "run[1].options: forgetting: not an option"),
    (("options = { window = 100 }", "options = { speed = 1 }"), "run[1].options: unknown key"),
    (("model = \"robot-2d\"", "model = \"robot-4d\""), "plant.model: unknown model"),
    (("duration = 3.0", "duration = \"long\""), "experiment.duration: expected float"),
    (("x0 = [0.0, 0.1, 0.0, 0.0]", "x0 = [0.0, 0.1]"), "experiment.x0: expected 4 numbers"),
    (("noise_states = [\"theta_m\", \"theta_b\"]", "noise_states = [\"tilt\"]"),
     "experiment.noise_states[0]: unknown state"),
    (("title = \"mini\"", "title = \"mini\"\ncolour = 1"), "spec: unknown key(s) ['colour']"),
    (("noise_std = 0.4e-6", "noise_std = -1.0"), "run[1].noise_std: expected values >= 0"),
    (("noise_std = 0.4e-6", "noise_std = 0.4e-6\noffset = \"yes\""),
     'run[1].offset: expected true, false or "auto", got \'yes\''),
    (("noise_std = 0.4e-6", "noise_std = 0.4e-6\noffset = 1"),
     "run[1].offset: expected bool or str"),
    (("options = { window = 100 }", "options = { window = 5 }\noffset = true"),
     "run[1].options: window"),
])
def test_bad_specs_name_the_key(tmp_path, capsys, edit, match):
    import tomllib

    text = SPEC.replace(*edit)
    assert text != SPEC
    with pytest.raises(SpecError, match=match.replace("[", r"\[").replace("]", r"\]")
                       .replace("(", r"\(").replace(")", r"\)")):
        parse_spec(tomllib.loads(text))
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["online", str(path), "--json"]) == 2
    captured = capsys.readouterr()
    assert match in json.loads(captured.out)["error"]
    assert captured.err.count("\n") == 1 and "Traceback" not in captured.err


def test_shipped_chapter4_spec_parses():
    from pathlib import Path

    from ddpp_opt.online import load_spec

    spec = load_spec(Path(__file__).parent.parent / "formulations" / "chapter-4-online.toml")
    runs = {(r["variant"], r["noise_std"]) for r in spec["runs"]}
    assert {("algorithm1", 0.0), ("algorithm1", 0.4e-6), ("window-tls", 0.4e-6)} <= runs
    ex = spec["experiment"]
    assert ex["duration"] == 20.0 and np.isclose(np.rad2deg(ex["x0"][1]), 6.0)
    assert np.allclose(np.sort_complex(ex["poles"]), np.sort_complex(POLES))


CHAPTER4_BEFORE_OFFSET = {  # `ddpp online formulations/chapter-4-online.toml --json` at 1ebb1c0
    # label: (updates, final_F_rel_error, rho_true_max_settled, state_rms_last)
    "Algorithm 1, noise-free (Figs. 4.2-4.3)":
        (1984, 7.639660995836005e-06, 0.9544638953478988, 0.13086362603786875),
    "Algorithm 1, noisy (Figs. 4.4-4.5)":  # diverges (chaotic): nothing to compare (1186
        (None, None, None, None),  # updates in sessions 1-9, 594 on an AMD EPYC host)
    "sliding-window TLS (recommended), noisy":
        (1990, 0.036075720725045855, 0.9741870659907493, 0.12792922289606873),
    "exponential forgetting TLS, noisy":
        (1990, 0.035484997281254455, 0.9641443557243641, 0.1278253838854828),
    "sliding-window TLS, noisy, 1% dropped samples":
        (1948, 0.03676757238842492, 0.9741880973321903, 0.1278604038202478),
    "sliding-window TLS, noisy, sensor burst at 10 s":
        (1939, 0.03607572068654279, 0.9741870659907493, 0.12792923724422475),
}


def test_shipped_chapter4_spec_meets_the_acceptance_numbers():
    from pathlib import Path

    from ddpp_opt.online import load_spec, run_spec

    spec = load_spec(Path(__file__).parent.parent / "formulations" / "chapter-4-online.toml")
    out = {r["label"]: r["summary"] for r in run_spec(spec)}
    for s in out.values():
        assert s["nonfinite"] == 0 and s["first_update_k"] == 5
        if s["variant"] == "algorithm1" and s["noise_std"] > 0:
            assert s["rho_true_max_settled"] > 1  # the documented failure
            continue
        assert s["diverged_k"] is None and s["max_tilt_deg"] < 11
        assert s["rho_true_max_settled"] < 1
        assert s["state_rms_last"] <= 2 * s["state_rms_ideal_last"]
        assert s["final_F_rel_error"] <= (1e-2 if s["noise_std"] == 0 else 0.1)
    for label, (updates, f_err, rho, rms) in CHAPTER4_BEFORE_OFFSET.items():
        s = out[label]  # the default offset=False: the numbers from before issue 11's offsets
        assert s["offset"] is False
        assert s["updates"] == updates if updates is not None else s["diverged_k"] is not None
        if f_err is not None:  # to rounding carried through 2000 steps of a closed loop:
            # another machine's BLAS kernels (AMD EPYC, OpenBLAS Haswell) moved them by up to
            # 3.1e-6 (Algorithm 1's final F error, itself 7.6e-6: 2.3e-11 absolute), 1.1e-8
            # (its rho) and 6e-10 (the TLS runs); a change of method moves them by far more
            assert s["final_F_rel_error"] == pytest.approx(f_err, rel=1e-5)
            assert s["rho_true_max_settled"] == pytest.approx(rho, rel=1e-6)
            assert s["state_rms_last"] == pytest.approx(rms, rel=1e-6)


# ------------------------------------------------------------------ offsets (issue 11, item 1)
def affine_feed(est, A, B, c, F0, rng, steps):
    """Noiseless affine plant ``x(k+1) = A x + B u + c`` under the fixed gain F0 with uniform
    excitation; returns the last OnlineStep."""
    n, m = B.shape
    x, u = rng.standard_normal(n), None
    for _ in range(steps):
        step = est.update(x, u)
        u = F0 @ x + rng.uniform(-1, 1, m)
        x = A @ x + B @ u + c
    return step


def affine_case(seed, n=4, m=1):
    from problems import random_closed_loop

    A, B, F0, _ = random_closed_loop(n, m, seed)
    rng = np.random.default_rng(100 + seed)
    return A, B, F0, 1e-2 * rng.standard_normal(n), spread_poles(rng, n) * 0.8


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize("seed,m", [(0, 1), (1, 1), (2, 2)])
def test_offset_recovers_gain_and_constant_on_noiseless_affine_data(variant, seed, m):
    """Every variant with offset=True: exact poles and c; without it the gain is wrong."""
    A, B, F0, c, poles = affine_case(seed, m=m)
    target = Target.from_poles(poles, m=m) if m > 1 else poles
    est = OnlineEstimator(target, variant, m=m, offset=True)
    step = affine_feed(est, A, B, c, F0, np.random.default_rng(seed), 300)
    assert est.first_update_k == 4 + m + 1  # one transition more than without the offset
    assert est.updates > 250 and step.offset == "fitted"
    assert metrics.pole_error(A, B, step.F, poles) < 1e-7
    assert np.abs(step.c - c).max() < 1e-8
    Acl = A + B @ step.F
    assert np.allclose(step.x_eq, Acl @ step.x_eq + c, atol=1e-8)  # the true equilibrium
    assert np.allclose(step.u_eq, step.F @ step.x_eq)
    plain = OnlineEstimator(target, variant, m=m, check="none")  # the same data, no offset
    step0 = affine_feed(plain, A, B, c, F0, np.random.default_rng(seed), 300)
    assert step0.c is None and step0.offset == "off"
    assert metrics.pole_error(A, B, step0.F, poles) > 0.05  # measured 0.13-6.1


@pytest.mark.parametrize("variant", VARIANTS)
def test_offset_on_offset_free_noiseless_data_is_still_exact(variant):
    A, B, F0, _, poles = affine_case(3)
    est = OnlineEstimator(poles, variant, offset=True)
    step = affine_feed(est, A, B, np.zeros(4), F0, np.random.default_rng(3), 200)
    assert metrics.pole_error(A, B, step.F, poles) < 1e-7
    assert np.abs(step.c).max() < 1e-10


@pytest.mark.parametrize("variant", VARIANTS)
def test_offset_auto_fits_the_constant_only_when_there_is_one(variant):
    A, B, F0, c, poles = affine_case(4)
    est = OnlineEstimator(poles, variant, offset="auto")
    step = affine_feed(est, A, B, c, F0, np.random.default_rng(4), 400)
    assert step.offset.startswith("auto") and step.offset.endswith(": fitted")
    assert metrics.pole_error(A, B, step.F, poles) < 1e-7 and np.abs(step.c - c).max() < 1e-8
    rng = np.random.default_rng(5)
    est = OnlineEstimator(poles, variant, offset="auto")
    n, x, u = 4, rng.standard_normal(4), None
    for _ in range(400):  # offset-free, with process noise: the test must not fire
        step = est.update(x, u)
        u = F0 @ x + rng.uniform(-1, 1, 1)
        x = A @ x + B @ u + 1e-3 * rng.standard_normal(n)
    assert step.offset.endswith("not fitted") and not step.c.any()


def test_offset_auto_uses_the_evidence_wald_test_on_the_window():
    """The statistic in the step is evidence.offset_test's on the last `window` samples."""
    from ddpp_opt.evidence import offset_test

    A, B, F0, c, poles = affine_case(6)
    rng = np.random.default_rng(6)
    est = OnlineEstimator(poles, "window-ls", window=50, offset="auto")
    x, u, xs, us = rng.standard_normal(4), None, [], []
    for _ in range(101):
        xm = x + 1e-3 * rng.standard_normal(4)
        est.update(xm, u)
        u = F0 @ xm + rng.uniform(-1, 1, 1)
        xs.append(xm)
        us.append(u)
        x = A @ x + B @ u + 0.2 * c
    X0, U0 = np.array(xs).T[:, -51:], np.array(us).T[:, -51:-1]
    use, stat = offset_test(X0, U0)
    assert f"Wald statistic {stat:.3g}" in est.update(x, u).offset
    assert ("not fitted" not in est.update(x, u).offset) == use


def test_offset_default_is_off_and_bad_values_are_rejected():
    est = OnlineEstimator(POLES, "window-tls")
    assert est.offset is False and est.c is None
    for bad in ("yes", 1, None):
        with pytest.raises(InvalidParameterError, match="offset: expected True, False or"):
            OnlineEstimator(POLES, "window-tls", offset=bad)
    with pytest.raises(InvalidParameterError, match="window"):
        OnlineEstimator(POLES, "window-ls", window=5, offset=True)  # needs n + m + 1 = 6
    assert OnlineEstimator(POLES, "algorithm1", offset=True).window == 6


def test_offset_window_ls_equals_the_offline_centred_solve():
    """window-ls with offset=True = place(..., offset=True) with LS on the same window."""
    A, B, F0, c, poles = affine_case(7)
    rng = np.random.default_rng(7)
    est = OnlineEstimator(Target.from_poles(poles), "window-ls", window=40, offset=True,
                          check="none", gate=None)
    x, u, xs, us = rng.standard_normal(4), None, [], []
    for _ in range(60):
        xm = x + 1e-3 * rng.standard_normal(4)
        step = est.update(xm, u)
        u = F0 @ xm + rng.uniform(-1, 1, 1)
        xs.append(xm)
        us.append(u)
        x = A @ x + B @ u + c
    X0, U0 = np.array(xs).T[:, -41:], np.array(us).T[:, -41:-1]
    p = place(Trajectory(X0, U0), Target.from_poles(poles), method="ls", offset=True)
    assert np.allclose(step.F, p.F, rtol=1e-8, atol=1e-10)
    assert np.allclose(step.c, p.c, rtol=1e-6, atol=1e-10)


def test_spec_offset_key_reaches_the_estimator_and_the_summary():
    import tomllib

    from ddpp_opt.online import run_spec

    text = SPEC.replace("options = { window = 100 }",
                        "options = { window = 100 }\noffset = \"auto\"")
    spec = parse_spec(tomllib.loads(text))
    assert [r["offset"] for r in spec["runs"]] == [False, "auto"]
    out = [r["summary"] for r in run_spec(spec)]
    assert [s["offset"] for s in out] == [False, "auto"]
    assert out[1]["diverged_k"] is None and out[1]["rho_true_max_settled"] < 1


@pytest.mark.parametrize("variant", [v for v in VARIANTS if v != "algorithm1"])
def test_offset_with_prefilter_is_exact(variant):
    """The moving average (3.11) maps the constant to itself: centring after it is exact."""
    A, B, F0, c, poles = affine_case(8)
    est = OnlineEstimator(poles, variant, prefilter=3, offset=True)
    step = affine_feed(est, A, B, c, F0, np.random.default_rng(8), 300)
    assert metrics.pole_error(A, B, step.F, poles) < 1e-7 and np.abs(step.c - c).max() < 1e-8


def test_offset_dropped_sample_is_predicted_with_the_constant():
    A, B, F0, c, poles = affine_case(9)
    rng = np.random.default_rng(9)
    est = OnlineEstimator(poles, "window-tls", offset=True)
    affine_feed(est, A, B, c, F0, rng, 250)
    x_prev, u = est._x_prev.copy(), rng.uniform(-1, 1, 1)
    step = est.update(np.full(4, np.nan), u)
    assert step.reason == "nonfinite"
    assert np.allclose(step.x, A @ x_prev + B @ u + c, atol=1e-8)


def test_run_online_records_the_constant_with_the_offset():
    A, B, _, c, poles = affine_case(10)

    class Affine:  # closed by the estimator's own gain from F(0) = 0
        n, m, h = 4, 1, None

        def step(self, x, u):
            return A @ x + B @ u + c

    v = np.random.default_rng(10).uniform(-1, 1, (1, 300))
    run = run_online(Affine(), OnlineEstimator(poles, "window-tls", offset=True), v, np.ones(4))
    assert run.c.shape == (4, 300) and np.abs(run.c[:, -1] - c).max() < 1e-8
    assert metrics.pole_error(A, B, run.F[:, :, -1], poles) < 1e-7
    assert run_online(Affine(), OnlineEstimator(poles, "window-tls"), v, np.ones(4)).c is None


@pytest.mark.parametrize("variant", ["forgetting-ls", "forgetting-tls"])
def test_forgetting_with_offset_equals_weighted_fit_with_an_intercept(variant):
    """Weighted centring = the weighted LS (TLS) with the n free constants g = T c appended to
    X explicitly (one column per row block i of (1.17); the TLS leaves them error-free)."""
    A, B, rng = plant(seed=4)
    target = Target.from_poles([0.3, 0.5, 0.6, 0.7])
    lam = 0.9
    est = OnlineEstimator(target, variant, forgetting=lam, check="none", gate=None, offset=True)
    c = np.array([0.05, -0.02, 0.01, 0.03])
    n, m = 4, 1
    x, u, xs, us = rng.standard_normal(n), None, [], []
    F = stable_gain(A, B, 4)
    for _ in range(60):
        xm = x + 1e-2 * rng.standard_normal(n)
        est.update(xm, u)
        u = F @ xm + rng.uniform(-1, 1, m)
        xs.append(xm)
        us.append(u)
        x = A @ x + B @ u + c
    xs, us = np.array(xs).T, np.array(us).T
    K = us.shape[1] - 1
    X, U = kron_system(xs[:, 1:K + 1], xs[:, :K], us[:, :K], target.Ad, target.Bd)
    G = np.kron(np.eye(n), np.ones((K, 1)))  # rows (i, j): the constant g_i
    w = np.tile(np.sqrt(lam ** np.arange(K - 1, -1, -1.0)), n)
    Xw, Uw, Gw = X * w[:, None], U * w, G * w[:, None]
    if variant == "forgetting-ls":
        eta = np.linalg.lstsq(np.hstack([Xw, Gw]), Uw, rcond=None)[0][:20]
    else:  # mixed LS-TLS: project the exact columns G out, then TLS
        Qg = np.linalg.qr(Gw)[0]
        M = np.column_stack([Xw, Uw])
        M = M - Qg @ (Qg.T @ M)
        v = np.linalg.svd(M)[2][-1]
        eta = v[:20] / -v[20]
    rtol = 1e-8 if variant == "forgetting-ls" else 1e-5  # (TLS: warm-started tracking)
    assert np.allclose(est.F, eta[16:][None], rtol=rtol)
