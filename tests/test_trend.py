"""``offset="trend"``: the plant term ``c + d k / N`` of a drifting sensor bias (issue 11; the
drift the verdict detects, :func:`ddpp_opt.structure.drift`)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ddpp_opt import Status, Trajectory, place
from ddpp_opt import battery as bt
from ddpp_opt.cli import main as cli_main
from ddpp_opt.errors import InvalidParameterError, RankDeficientError
from ddpp_opt.identity import centred
from ddpp_opt.online import OnlineEstimator
from ddpp_opt.spec import PlaceOptions


def drifting_case(seed=0, N=240, rate=1e-3):
    """Noiseless batch-reactor data under feedback on a drifting sensor: the recorded states
    are ``y(k) = x(k) + b0 + r k`` and ``u = F0 y + v``. By hand, ``y(k+1) = A y(k) + B u(k)
    + (I - A) b0 + r + (I - A) r k``, i.e. ``c = (I - A) b0 + r`` and ``d = (I - A) r N`` in
    ``c + d k / N``."""
    plant = bt.make_plant("batch-reactor")
    rng = np.random.default_rng(seed)
    n, m = plant.n, plant.m
    b0, r = 0.1 * rng.standard_normal(n), rate * rng.standard_normal(n)
    x, y = np.zeros((n, N + 1)), np.zeros((n, N + 1))
    x[:, 0] = rng.standard_normal(n)
    v, u = rng.uniform(-1, 1, (m, N)), np.zeros((m, N))
    for k in range(N + 1):
        y[:, k] = x[:, k] + b0 + r * k
        if k < N:
            u[:, k] = plant.F0 @ y[:, k] + v[:, k]
            x[:, k + 1] = plant.A @ x[:, k] + plant.B @ u[:, k]
    eye = np.eye(n)
    return plant, (eye - plant.A) @ b0 + r, (eye - plant.A) @ r * N, Trajectory(y, u, v)


def true_error(plant, F):
    return bt.evaluate_gain(plant.A, plant.B, F, plant.poles)[0]


TREND_METHODS = [("ls", {}), ("tls", {}), ("two-step", {}), ("iv", {}), ("stable_t", {}),
                 ("eiv", {}), ("eiv", {"backend": "casadi"}), ("auto", {})]


@pytest.mark.parametrize("method,kw", TREND_METHODS)
def test_trend_recovers_the_gain_and_the_hand_derived_terms(method, kw):
    """Noiseless drifting data (:func:`drifting_case`): with ``offset="trend"`` every
    formulation places the true poles to 1e-7 and reports c and d as derived by hand; the
    equilibrium is the identified closed loop's for the constant c + d (k = N)."""
    plant, c, d, traj = drifting_case()
    p = place(traj, plant.poles, method=method, offset="trend", **kw)
    assert p.status is Status.OPTIMAL, p.message
    assert p.offset == "trend"
    assert true_error(plant, p.F) <= 1e-7
    assert np.allclose(p.c, c, rtol=1e-6, atol=1e-9)
    assert np.allclose(p.d, d, rtol=1e-6, atol=1e-9)
    assert np.allclose((p.A + p.B @ p.F) @ p.x_eq + p.c + p.d, p.x_eq, atol=1e-9)
    assert np.allclose(p.u_eq, p.F @ p.x_eq)


def test_eiv_backends_agree_on_noisy_drifting_data():
    """Measurement noise 1e-3 on the drifting window: the structured solver and IPOPT reach
    the same optimum of the EIV problem with the trend (F, c and d to 1e-6 relative)."""
    plant, _, _, traj = drifting_case()
    rng = np.random.default_rng(5)
    noisy = Trajectory(traj.x + 1e-3 * rng.standard_normal(traj.x.shape), traj.u, traj.v)
    kw = {"method": "eiv", "offset": "trend", "noise_std": [1e-3] * 4}
    a = place(noisy, plant.poles, **kw)
    b = place(noisy, plant.poles, backend="casadi", **kw)
    assert a.ok and b.ok, (a.message, b.message)
    for x, y in ((a.F, b.F), (a.c, b.c), (a.d, b.d)):
        assert np.linalg.norm(x - y) <= 1e-6 * np.linalg.norm(y)


@pytest.mark.parametrize("method", ["ls", "two-step", "eiv"])
def test_a_constant_alone_is_a_trend_with_d_zero(method):
    """Without a drift (rate 0) the trend fit finds d = 0 and the gain of ``offset=True``."""
    plant, c, d, traj = drifting_case(rate=0.0)
    a = place(traj, plant.poles, method=method, offset=True)
    b = place(traj, plant.poles, method=method, offset="trend")
    assert np.allclose(b.d, 0.0, atol=1e-9) and np.allclose(b.c, c, atol=1e-9)
    assert np.linalg.norm(b.F - a.F) <= 1e-7 * np.linalg.norm(a.F)


def test_without_the_trend_the_verdict_measures_the_drifts_damage():
    """``offset=True`` on the drifting window: a constant cannot absorb the drift and the gain
    misses the true poles; the verdict, judged on models with the trend, measures that miss
    (to 10 %), names the drift and the remedy, and calls the gain suspect once the miss is
    large (a 10x faster drift)."""
    plant, _, _, traj = drifting_case()
    p = place(traj, plant.poles, method="ls", offset=True)
    err = true_error(plant, p.F)
    assert err > 1e-3 and abs(p.verdict.pole_error - err) <= 0.1 * err
    assert "drift" in p.message and "offset='trend'" in p.message
    plant, _, _, traj = drifting_case(rate=1e-2)
    p = place(traj, plant.poles, method="ls", offset=True)
    assert true_error(plant, p.F) > 0.1 and p.status is Status.SUSPECT


@pytest.mark.parametrize("method", ["ls", "tls", "two-step", "eiv"])
def test_trend_gain_does_not_depend_on_units(method):
    """States in S = diag(1e-6, 1, 1, 1e3): the physical gain ``F_S S`` to 1e-6 relative,
    the true poles to 1e-7 and d in the new units ``S d``."""
    S = np.diag([1e-6, 1.0, 1.0, 1e3])
    plant, _, _, traj = drifting_case()
    a = place(traj, plant.poles, method=method, offset="trend")
    b = place(Trajectory(S @ traj.x, traj.u, traj.v), plant.poles, method=method,
              offset="trend")
    assert np.linalg.norm(b.F @ S - a.F) <= 1e-6 * np.linalg.norm(a.F)
    assert true_error(plant, b.F @ S) <= 1e-7
    assert np.allclose(b.d, S @ a.d, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("method", ["ls", "two-step", "auto"])
def test_offset_auto_fits_the_trend_of_a_drifting_window_only(method):
    """The default ``offset="auto"``: a drifting window gets the trend (the drift test fires;
    ``info["offset"]`` says so) and the exact gain; a constant alone gets the constant."""
    plant, _, d, traj = drifting_case()
    p = place(traj, plant.poles, method=method)
    assert p.offset == "trend" and "c + d k / N fitted" in p.info["offset"]
    assert true_error(plant, p.F) <= 1e-7 and np.allclose(p.d, d, rtol=1e-6)
    plant, _, _, traj = drifting_case(rate=0.0)
    p = place(traj, plant.poles, method=method)
    assert p.offset is True and "trend" not in p.info["offset"]


def test_offset_auto_needs_the_instrumental_variable_test_to_confirm_a_drift():
    """The stress-short battery's planar quadrotor, meas 3e-2, N = 60, seed 2 (docs/
    real-plants.md, session 13): measurement noise on its slow states makes the least-squares
    trend test fire (statistic 42.6 > 22.5) without any drift; the IV test does not confirm
    it (1.3), so no trend is fitted, and the verdict still judges on models with the trend."""
    spec = bt.load_spec("formulations/real-plants-stress-short.toml")
    plant = next(p for p in spec.plants if p.name == "planar-quadrotor")
    cond = next(c for c in spec.conditions if c.name == "meas-3e-2")
    case = bt.make_case(plant, cond, 2, burn_in=spec.burn_in)
    p = place(case.traj, case.poles, method="two-step")
    assert p.offset != "trend"
    assert "the instrumental-variable one does not" in p.info["offset"]
    assert "the window drifts" in p.message


def test_trend_with_the_prefilter_is_exact():
    """The FIR prefilter (3.11) maps a line in k to a line: the centring after it is exact."""
    plant, _, _, traj = drifting_case()
    p = place(traj, plant.poles, method="ls", offset="trend", prefilter=3)
    assert p.ok and true_error(plant, p.F) <= 1e-7


def test_an_input_on_a_line_fails_the_rank_test_with_the_trend():
    """An input ``u = 0.3 + 2 k / N`` (a ramp set point) cannot be told from the trend:
    centred on its line it is rounding, and the rank test (4.1) says so (it counted that row
    as full rank before, and every method returned a wrong gain as ``optimal``). With the
    constant alone the ramp excites and the gain is exact."""
    A, B = np.array([[0.9, 0.2], [0.0, 0.8]]), np.array([[0.0], [1.0]])
    N = 80
    u = 0.3 + 2 * np.arange(N)[None, :] / N
    x = np.zeros((2, N + 1))
    x[:, 0] = [1.0, -1.0]
    for k in range(N):
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    traj = Trajectory(x, u)
    with pytest.raises(RankDeficientError, match="centred on a line for the trend"):
        place(traj, [0.5, 0.6], offset="trend", verify=False)
    p = place(traj, [0.5, 0.6], offset=True)
    assert p.status is Status.OPTIMAL
    assert np.allclose(np.sort(np.linalg.eigvals(A + B @ p.F).real), [0.5, 0.6], atol=1e-8)


def test_short_windows_name_the_trend_in_the_length_message():
    """The trend takes two samples: N = n + m + 1 is too short for it, and the message (not
    a prefilter range like [1, 0]) says so."""
    plant, _, _, traj = drifting_case(N=7)
    with pytest.raises(RankDeficientError, match=r"n \+ m \+ 2 \(the offset's terms\) = 8"):
        place(traj, plant.poles, offset="trend", prefilter=1)


def test_compressed_factorization_with_the_trend_gives_the_dense_gain():
    """The window factor's centred compression (``WindowQR.compressed(2)``) against the dense
    QR of the explicitly centred system: the same gain to 1e-9."""
    plant, _, _, traj = drifting_case(N=400)
    kw = {"offset": "trend", "verify": False}
    a = place(traj, plant.poles, solver_options={"factorization": "compressed"}, **kw)
    b = place(traj, plant.poles, solver_options={"factorization": "dense"}, **kw)
    assert np.linalg.norm(a.F - b.F) <= 1e-9 * np.linalg.norm(b.F)


def test_offset_auto_fits_no_trend_without_an_instrumental_variable_fit(monkeypatch):
    """When the IV fit is not determined, the LS drift test alone does not fit the trend."""
    from ddpp_opt import evidence, structure

    plant, _, _, traj = drifting_case()
    X0, U0 = traj.window(0, None)
    assert structure.auto_offset(X0, U0)[0] == 2
    monkeypatch.setattr(evidence, "fit_iv", lambda *a, **k: None)
    level, why, drifts = structure.auto_offset(X0, U0)
    assert level == 1 and drifts is not None and "not determined" in why


def test_eiv_start_accepts_a_constant_alone_at_the_trend_level():
    from ddpp_opt.regression.eiv_structured import initial_terms

    plant, c, d, traj = drifting_case()
    X0, U0 = traj.window(0, None)
    C0 = initial_terms(X0, U0, plant.A, plant.B, 2, c0=c)
    assert np.array_equal(C0, np.column_stack([c, np.zeros(4)]))
    assert np.allclose(initial_terms(X0, U0, plant.A, plant.B, 2), np.column_stack([c, d]))


def warming_case(plant_name="maglev-fast", seed=4, amp=0.3):
    """The sensor battery's plant at meas 1e-3 with a bias that settles exponentially over
    the log, ``b (1 - exp(-3 k / K))`` at ``amp`` of each state's rms (added to the logged
    states; docs/real-plants.md, session 13)."""
    spec = bt.load_spec("formulations/real-plants-sensors.toml")
    plant = next(p for p in spec.plants if p.name == plant_name)
    case = bt.make_case(plant, bt.Condition("meas", meas=1e-3), seed, burn_in=spec.burn_in)
    x = case.traj.x
    K = x.shape[1]
    rng = np.random.default_rng(100 + seed)
    rms = np.sqrt(np.mean(case.traj.x_true ** 2, axis=1))
    b = amp * rms * rng.choice([-1, 1], x.shape[0])
    bias = b[:, None] * (1 - np.exp(-np.arange(K) / (K / 3)))[None, :]
    return case, Trajectory(x + bias, case.traj.u, case.traj.v)


def test_a_drift_that_settles_is_judged_on_models_with_its_curvature():
    """The fast maglev with a sensor warming up (seed 4): the fitted trend leaves the drift's
    curvature, and two-step's gain missed a true pole by 0.102 while vouched for at
    0.0058 +-0.062 on models with the trend alone. The curvature test fires, the verdict
    judges on models with ``e (k / N)^2`` and no longer vouches for it."""
    case, traj = warming_case()
    p = place(traj, case.poles, method="two-step", offset="trend")  # no step fitted
    assert p.offset == "trend" and case.score(p.F)[0] > 0.1
    assert p.status is Status.SUSPECT and "the drift is not linear" in p.message
    assert "e (k / N)^2" in p.message


def test_curvature_statistic_is_the_explicit_wald_statistic():
    """:func:`structure.curvature` against the explicit least-squares fit with the regressors
    ``[x u 1 t t^2]``: its statistic ``e^T Sigma^-1 e / (G^-1)_ee``."""
    from ddpp_opt.structure import curvature
    from ddpp_opt.window_qr import WindowQR

    case, traj = warming_case(seed=1)
    X0, U0 = traj.window(0, None)
    N = U0.shape[1]
    t = np.arange(N) / N
    Phi = np.vstack([X0[:, :-1], U0, np.ones(N), t, t * t])
    theta = np.linalg.lstsq(Phi.T, X0[:, 1:].T, rcond=None)[0].T
    E = X0[:, 1:] - theta @ Phi
    Sigma = E @ E.T / (N - Phi.shape[0])
    Gi = np.linalg.inv(Phi @ Phi.T)
    stat = theta[:, -1] @ np.linalg.solve(Sigma, theta[:, -1]) / Gi[-1, -1]
    msg = curvature(X0, U0, WindowQR(X0, U0).with_curve(X0, U0), level=1 - 1e-12)
    assert msg is not None
    assert float(msg.split("statistic ")[1].split(" ")[0]) == pytest.approx(stat, rel=1e-2)
    X1, U1 = drifting_case()[3].window(0, None)  # a linear drift
    assert curvature(X1, U1, WindowQR(X1, U1).with_curve(X1, U1)) is None


def test_the_curvature_column_is_added_without_a_new_qr():
    """``WindowQR.with_curve`` appends ``(k / N)^2`` to the factor by its projection: the
    R factors of named blocks with it equal (in absolute value) those of a QR of the explicit
    columns, to 1e-12 relative, with and without the recorded excitation; the other blocks
    are unchanged."""
    from ddpp_opt.window_qr import WindowQR, r_factor

    _, _, _, traj = drifting_case()
    X0, U0 = traj.window(0, None)
    N = U0.shape[1]
    t = np.arange(N) / N
    for V0 in (None, traj.v):
        a = WindowQR(X0, U0, V0)
        b = a.with_curve(X0, U0, V0)
        D = np.vstack([X0[:, :-1], U0, np.ones(N), t, t * t, X0[:, 1:]]).T
        want = np.abs(r_factor(D))
        got = np.abs(b.r("x", "u", "1", "t", "t2", "y"))
        assert np.linalg.norm(got - want) <= 1e-12 * np.linalg.norm(want)
        np.testing.assert_allclose(np.abs(b.r("x", "u", "y")), np.abs(a.r("x", "u", "y")),
                                   rtol=1e-12, atol=1e-12)


def test_fits_with_the_curvature_recover_a_quadratic_drift():
    """Noiseless data with ``c + d k / N + e (k / N)^2`` in the plant equation: the LS and IV
    fits with ``offset=3`` recover A, B and e exactly."""
    from ddpp_opt import evidence
    from ddpp_opt.window_qr import WindowQR

    plant = bt.make_plant("batch-reactor")
    rng = np.random.default_rng(3)
    n, m, N = plant.n, plant.m, 300
    c, d, e = (0.1 * rng.standard_normal(n) for _ in range(3))
    x, u = np.zeros((n, N + 1)), np.zeros((m, N))
    v = rng.uniform(-1, 1, (m, N))
    for k in range(N):
        u[:, k] = plant.F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = plant.A @ x[:, k] + plant.B @ u[:, k] + c + d * k / N + e * (k / N) ** 2
    w = WindowQR(x, u, v).with_curve(x, u, v)
    for fit in (evidence.fit_ls(x, u, 3, w), evidence.fit_iv(x, u, v, 3, wqr=w)):
        assert np.allclose(fit.A, plant.A, atol=1e-9) and np.allclose(fit.B, plant.B, atol=1e-9)
        assert np.allclose(fit.e, e, atol=1e-8) and np.allclose(fit.d, d, atol=1e-8)


def test_noise_estimate_with_the_curvature_sees_no_measurement_noise_under_process_noise():
    """The lag-1 noise estimate (:func:`evidence.noise_variance`) on models with ``offset=3``
    must shift the terms to sample k - 1 (``e (k - 1)^2 / N^2``): with process noise only no
    channel is significant; without that shift (``e`` dropped) two channels were (z 46, 35)."""
    from dataclasses import replace

    from ddpp_opt import evidence
    from ddpp_opt.window_qr import WindowQR

    plant = bt.make_plant("batch-reactor")
    rng = np.random.default_rng(3)
    n, m, N = plant.n, plant.m, 3000
    c, d, e = (rng.standard_normal(n) for _ in range(3))
    x, u = np.zeros((n, N + 1)), np.zeros((m, N))
    v = rng.uniform(-1, 1, (m, N))
    for k in range(N):
        u[:, k] = plant.F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = (plant.A @ x[:, k] + plant.B @ u[:, k] + c + d * k / N
                       + e * (k / N) ** 2 + 1e-2 * rng.standard_normal(n))
    w = WindowQR(x, u, v).with_curve(x, u, v)
    iv = evidence.fit_iv(x, u, v, 3, wqr=w)
    assert (evidence.noise_variance(x, u, iv, 3, w)[1] < evidence.NOISE_Z).all()
    assert (evidence.noise_variance(x, u, replace(iv, e=None), 3, w)[1] > evidence.NOISE_Z).any()


def test_centred_is_the_least_squares_residual_on_a_line():
    """:func:`centred` at level 2 against the explicit least-squares fit of ``a + b k``."""
    rng = np.random.default_rng(1)
    Y = rng.standard_normal((3, 50)) + np.arange(50) * 0.1
    K = np.vstack([np.ones(50), np.arange(50)]).T
    expect = Y - (K @ np.linalg.lstsq(K, Y.T, rcond=None)[0]).T
    assert np.allclose(centred([Y], 2)[0], expect, atol=1e-12)
    assert np.allclose(centred([Y], 1)[0], Y - Y.mean(axis=1, keepdims=True))


def test_bad_offsets_are_rejected_with_the_argument_named():
    plant, _, _, traj = drifting_case()
    with pytest.raises(InvalidParameterError, match="offset"):
        place(traj, plant.poles, offset="linear")
    with pytest.raises(InvalidParameterError, match="offset.*trend.*not available online"):
        OnlineEstimator(plant.poles, m=2, offset="trend")
    assert PlaceOptions.from_toml({"offset": "trend"}).offset == "trend"


def test_cli_place_with_trend_reports_d(tmp_path, capsys):
    plant, _, d, traj = drifting_case()
    path = tmp_path / "log.npz"
    traj.save(path)
    poles = ",".join(f"{p.real:.15g}{p.imag:+.15g}j" for p in plant.poles)
    code = cli_main(["place", str(path), "--poles", poles, "--offset", "trend", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["offset"] == "trend"
    assert np.allclose(out["d"], d, rtol=1e-6, atol=1e-9)
    assert cli_main(["place", str(path), "--poles", poles]) == 0  # offset auto: the trend
    text = capsys.readouterr().out
    assert "trend d = " in text and "offset decision: auto: a trend" in text
