"""A constant that steps mid-window (a load that changes, a sensor that jumps): the sup-Wald
test :func:`ddpp_opt.structure.offset_step` and the verdict's models with the step
(docs/real-plants.md, session 14)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ddpp_opt import Status, Trajectory, evidence, place
from ddpp_opt import battery as bt
from ddpp_opt.errors import SpecError
from ddpp_opt.structure import offset_step
from ddpp_opt.window_qr import WindowQR, break_grid, r_factor


def stepping_case(N=400, step=0.05, kb=170, meas=0.0, proc=0.0, seed=0, kb2=None):
    """Batch-reactor data under feedback, ``x(k+1) = A x + B u + c + c_s [k >= kb] + w``
    (a load that changes at kb; with ``kb2`` once more there, by ``-2 c_s``), recorded with
    white measurement noise ``meas``."""
    plant = bt.make_plant("batch-reactor")
    rng = np.random.default_rng(seed)
    n, m = plant.n, plant.m
    c, cs = 0.01 * rng.standard_normal(n), step * rng.standard_normal(n)
    kb2 = N + 1 if kb2 is None else kb2
    x, y = np.zeros((n, N + 1)), np.zeros((n, N + 1))
    v, u = rng.uniform(-1, 1, (m, N)), np.zeros((m, N))
    for k in range(N + 1):
        y[:, k] = x[:, k] + meas * rng.standard_normal(n)
        if k < N:
            u[:, k] = plant.F0 @ y[:, k] + v[:, k]
            x[:, k + 1] = (plant.A @ x[:, k] + plant.B @ u[:, k] + c + cs * (k >= kb)
                           - 2 * cs * (k >= kb2) + proc * rng.standard_normal(n))
    return plant, cs, Trajectory(y, u, v)


def explicit_scores(X0, U0, terms_t=True):
    """Per candidate kb (every sample of the trimmed range) the score statistic of a step
    ``[k >= kb]`` added to the explicit least-squares fit on ``[x u 1 t]``."""
    N, n = U0.shape[1], X0.shape[0]
    k = np.arange(N)
    Phi = np.vstack([X0[:, :-1], U0, np.ones(N)] + ([k / N] if terms_t else []))
    theta = np.linalg.lstsq(Phi.T, X0[:, 1:].T, rcond=None)[0].T
    E = X0[:, 1:] - theta @ Phi
    Si = np.linalg.inv(E @ E.T / (N - Phi.shape[0]) + np.diag(
        evidence.rounding_floor(np.max(np.abs(X0), axis=1))))
    G = Phi @ Phi.T
    out = {}
    grid = break_grid(N)
    for kb in range(grid[0], grid[-1] + 1):
        s = (k >= kb).astype(float)
        ss = s @ s - (Phi @ s) @ np.linalg.solve(G, Phi @ s)
        out[kb] = (E @ s) @ Si @ (E @ s) / ss
    return out, n


def test_tails_are_the_sums_of_the_rows_from_each_candidate():
    """``WindowQR.tails``: per candidate kb of ``break_grid(N)`` the sum of the regression
    matrix's rows k >= kb, computed before the QR overwrote it."""
    _, _, traj = stepping_case(meas=1e-3)
    X0, U0 = traj.window(0, None)
    for V0 in (None, traj.v):
        w = WindowQR(X0, U0, V0)
        D = w.design(X0, U0, V0)
        want = np.array([D[kb - 1:].sum(axis=0) for kb in w.grid])
        np.testing.assert_allclose(w.tails, want, rtol=1e-12, atol=1e-12 * np.abs(D).max())
        assert np.allclose(D.T @ D, w.R.T @ w.R, rtol=1e-10, atol=1e-9)  # D = Q R


def test_break_grid_is_trimmed_and_spaced():
    """Candidates in [0.15 N, 0.85 N], at most 40, at least 2 apart; none for tiny windows."""
    for N in (15, 60, 240, 2000):
        g = break_grid(N)
        assert g.size <= 40 and g[0] >= 0.15 * N and g[-1] <= 0.85 * N
        assert np.all(np.diff(g) >= 2)
    assert break_grid(3).size == 0


def test_the_step_columns_are_added_without_a_new_qr():
    """``WindowQR.with_step`` appends ``[k >= kb]`` and ``[k - 1 >= kb]`` by their projection:
    the Gram matrix of the new factor equals the explicit columns' (1e-12 relative), also on a
    factor that already has the curvature column (the columns appended before are kept), and
    the new columns' tails are their sums from each candidate."""
    _, _, traj = stepping_case(meas=1e-3)
    X0, U0 = traj.window(0, None)
    N, kb = U0.shape[1], 170
    k = np.arange(1, N)
    s, sl = (k >= kb).astype(float), (k >= kb + 1).astype(float)
    for base in (WindowQR(X0, U0, traj.v), WindowQR(X0, U0, traj.v).with_curve(X0, U0, traj.v)):
        b = base.with_step(X0, U0, traj.v, kb)
        C = np.column_stack([base.design(X0, U0, traj.v), s, sl])
        np.testing.assert_allclose(b.R.T @ b.R, C.T @ C, rtol=1e-12, atol=1e-12 * N)
        assert np.allclose(b.tails[:, -2:], [[s[j - 1:].sum(), sl[j - 1:].sum()]
                                             for j in b.grid])
        want = np.abs(r_factor(np.column_stack([
            np.vstack([X0[:, :-1], U0, np.ones(N), (np.arange(N) >= kb), X0[:, 1:]]).T])))
        got = np.abs(b.r("x", "u", "1", "s1", "y"))
        assert np.linalg.norm(got - want) <= 1e-10 * np.linalg.norm(want)


def test_step_statistic_is_the_explicit_score_statistic():
    """:func:`offset_step` against the explicit least-squares fit: the step it reports is the
    sample of the largest score statistic near the best candidate (here: the true step), with
    that statistic; a window without a step, or with a linear drift, does not trip it."""
    _, _, traj = stepping_case(step=0.02, meas=1e-3)
    X0, U0 = traj.window(0, None)
    wqr = WindowQR(X0, U0)
    why, kb = offset_step(X0, U0, None, wqr, ("1", "t"))
    scores, _ = explicit_scores(X0, U0)
    assert kb == 170 == max(scores, key=scores.get)
    assert float(why.split("statistic ")[1].split(" ")[0]) == pytest.approx(scores[kb], rel=1e-2)
    _, _, clean = stepping_case(step=0.0, meas=1e-3)
    X1, U1 = clean.window(0, None)
    assert offset_step(X1, U1, None, WindowQR(X1, U1), ("1", "t")) is None
    rng = np.random.default_rng(5)
    drift = X1 + np.outer(0.05 * rng.standard_normal(X1.shape[0]), np.arange(X1.shape[1]))
    assert offset_step(drift, U1, None, WindowQR(drift, U1), ("1", "t")) is None


def test_clean_windows_do_not_trip_the_step_test():
    """White measurement or process noise, no step: the test stays silent in all of 48
    battery windows (6 plants x 2 conditions x 4 seeds)."""
    fired = 0
    for name in ("batch-reactor", "two-mass-spring", "light-modes", "random-6x2", "scipy-car",
                 "cartpole-fast"):
        plant = bt.make_plant(name)
        for cond in (bt.Condition("m", meas=1e-2), bt.Condition("p", proc=1e-3)):
            for seed in range(4):
                X0, U0 = bt.make_case(plant, cond, seed).traj.window(0, None)
                fired += offset_step(X0, U0, None, WindowQR(X0, U0), ("1", "t")) is not None
    assert fired == 0


def test_fits_with_the_step_recover_it_and_the_noise_estimate_lags_it():
    """Noiseless data with a load step: LS and IV fits with the step recover A, B and c_s.
    Under process noise only, the lag-1 noise estimate on models with the step sees no
    measurement noise; with the step left out of its residuals it does."""
    plant, cs, traj = stepping_case()
    X0, U0 = traj.window(0, None)
    w = WindowQR(X0, U0, traj.v).with_step(X0, U0, traj.v, 170)
    for fit in (evidence.fit_ls(X0, U0, ("1", "s1"), w),
                evidence.fit_iv(X0, U0, traj.v, ("1", "s1"), wqr=w)):
        assert np.allclose(fit.A, plant.A, atol=1e-9) and np.allclose(fit.B, plant.B, atol=1e-9)
        assert np.allclose(fit.s["s1"], cs, atol=1e-9)
    plant, cs, traj = stepping_case(N=3000, kb=1300, step=0.2, proc=1e-2, seed=2)
    X0, U0 = traj.window(0, None)
    w = WindowQR(X0, U0, traj.v).with_step(X0, U0, traj.v, 1300)
    iv = evidence.fit_iv(X0, U0, traj.v, ("1", "s1"), wqr=w)
    assert (evidence.noise_variance(X0, U0, iv, ("1", "s1"), w)[1] < evidence.NOISE_Z).all()
    assert (evidence.noise_variance(X0, U0, replace(iv, s=None), ("1", "s1"), w)[1]
            > evidence.NOISE_Z).any()


def test_battery_conditions_step_and_jump():
    """``Condition.step`` adds ``step x rms`` to x(k+1) and ``jump`` to the recorded states
    from one sample in the middle of the window on; the other draws are unchanged, and a
    negative level is rejected with the key named."""
    plant = bt.make_plant("batch-reactor")
    clean = bt.make_case(plant, bt.Condition("c", meas=1e-3), 3)
    jump = bt.make_case(plant, bt.Condition("c", meas=1e-3, jump=0.1), 3)
    step = bt.make_case(plant, bt.Condition("c", step=0.1), 3)
    d = (jump.traj.x - jump.traj.x_true) - (clean.traj.x - clean.traj.x_true)
    ks = int(np.argmax(np.abs(d[0]) > 0))
    N = d.shape[1] - 1
    assert 0.3 * N - 1 <= ks <= 0.7 * N + 1
    assert np.allclose(d[:, :ks], 0) and np.allclose(d[:, ks:], d[:, -1:])
    rms = np.sqrt(np.mean(clean.traj.x_true ** 2, axis=1))
    assert np.allclose(np.abs(d[:, -1]), 0.1 * rms, rtol=0.3)
    xt, u = step.traj.x_true, step.traj.u
    r = xt[:, 1:] - plant.A @ xt[:, :-1] - plant.B @ u
    jumps = np.flatnonzero(np.abs(np.diff(r[0])) > 1e-9)
    assert jumps.size == 1 and np.allclose(r[:, : jumps[0] + 1], 0, atol=1e-12)
    with pytest.raises(SpecError, match="step"):
        bt.Condition.from_toml({"name": "x", "step": -1.0}, "conditions[0]")


def test_a_load_step_is_judged_on_models_with_the_step():
    """A load that changes mid-window: the verdict says where, and judges the gain on models
    with the step (:func:`offset_step`); a gain that is good on the true plant stays vouched
    for on such noiseless data."""
    plant, _, traj = stepping_case(step=0.02, meas=1e-4)
    p = place(traj, plant.poles, method="two-step", offset=True)  # not fitted: judged
    assert "the constant steps at k = 170" in p.message and "c_1 [k >= k_1]" in p.message
    assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] < 0.02
    assert p.status is Status.OPTIMAL


def test_a_bad_gain_under_a_load_step_is_no_longer_vouched_for():
    """The sensor battery's DC-motor servo (N = 120) with a load step of 0.1 of the rms
    (seed 3): two-step's gain misses a true pole by 0.11 and was vouched for on the
    instrumental-variable model (the step biases every model without it alike). The step
    test finds it, and on models with the step the verdict no longer vouches."""
    spec = bt.load_spec("formulations/real-plants-sensors.toml")
    plant = next(p for p in spec.plants if p.name == "dc-motor-servo")
    case = bt.make_case(plant, bt.Condition("loadstep-1e-1", meas=1e-3, step=1e-1), 3,
                        burn_in=spec.burn_in)
    p = place(case.traj, case.poles, method="two-step", offset=True)  # not fitted: judged
    assert case.score(p.F)[0] > 0.1
    assert p.status is Status.SUSPECT and "the constant steps at k = " in p.message


def test_two_steps_are_found_one_after_the_other():
    """A load that changes twice: the second step is found on top of the first, and the
    verdict's models have both (``c_1 [k >= k_1] + c_2 [k >= k_2]``); each column is appended
    to the factor by name."""
    plant, _, traj = stepping_case(step=0.02, meas=1e-4, kb=120, kb2=290)
    p = place(traj, plant.poles, method="two-step", offset=True)  # not fitted: judged
    assert "steps at k = 120" in p.message and "steps at k = 290" in p.message
    assert "c_1 [k >= k_1] + c_2 [k >= k_2]" in p.message
    X0, U0 = traj.window(0, None)
    w = WindowQR(X0, U0).with_step(X0, U0, None, 120).with_step(X0, U0, None, 290)
    assert w.step_at == (120, 290) and {"s1", "s1l", "s2", "s2l"} <= set(w._at)


def test_a_step_in_the_model_is_not_found_again():
    """Low noise, a step on a candidate of the grid: the next round's statistic at that
    candidate is rounding over rounding. It must not report the step again or one next to it
    (the review of session 14 found 132, 133, 131 here), and the verdict predicts the true
    pole error of the (biased) gain."""
    from ddpp_opt.structure import steps_in

    plant, _, traj = stepping_case(kb=132, meas=1e-9, seed=1)
    p = place(traj, plant.poles, method="two-step", offset=True)  # not fitted: judged
    assert p.message.count("the constant steps at") == 1 and "at k = 132 " in p.message
    p = place(traj, plant.poles, method="two-step")  # fitted; the verdict finds no other
    assert p.info["offset"].count("the constant steps at") == 1 and "at k = 132 " in p.info[
        "offset"] and "the constant steps at" not in p.message
    X0, U0 = traj.window(0, None)
    assert steps_in(X0, U0, None, WindowQR(X0, U0), 1)[1].step_at == (132,)


@pytest.mark.parametrize("kb", [132, 170])
def test_a_noiseless_step_is_found_in_any_units(kb):
    """Noiseless data whose only residual is the step (a rank-1 residual covariance): the step
    is found at its sample in raw units and with the channels in units 1e-3 ... 1e2."""
    from ddpp_opt.structure import steps_in

    _, _, traj = stepping_case(kb=kb)
    X0, U0 = traj.window(0, None)
    for S in (np.ones(X0.shape[0]), np.array([1e-3, 1.0, 1e2, 1.0])):
        Xs = S[:, None] * X0
        assert steps_in(Xs, U0, None, WindowQR(Xs, U0), 1)[1].step_at == (kb,)


@pytest.mark.parametrize("backend", ["structured", "casadi"])
def test_eiv_tls_start_fits_the_constant_and_the_step(backend):
    """eiv's ``init="tls"`` start fits the offset and the steps too (session 16: it was TLS on
    the prefiltered window without them, a start off by the constant; the structured backend
    then stopped up to 4.8e-9 from the exact gain on these noiseless windows, and at max_iter on
    one in odd units): noiseless data with a load step, every seed exact to 1e-9."""
    errs = []
    for seed in range(8):
        plant, _, traj = stepping_case(kb=170, step=0.05, seed=seed)
        p = place(traj, plant.poles, method="eiv", backend=backend, init="tls",
                  noise_std=[1e-6] * 4)
        assert p.ok and "1 step(s) of the constant fitted" in p.info["offset"]
        errs.append(bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0])
    assert max(errs) < 1e-9, errs


def test_drift_and_curvature_statistics_do_not_depend_on_units():
    """The review's case (session 16): noiseless data of the random 6x2 plant with two load
    steps, which the constant, trend and curvature tests (no step columns) see as a drift;
    their residual covariance then has rank 2 < n, and with only the rounding floor the Wald
    statistics depended on the channels' units (before: NaN in unit scales, -9e17 / 3.1e3 /
    410 in units 1e-3 ... 1e3). With the relative floor of the step test they are finite and
    the same in any units (to 1e-6)."""
    from ddpp_opt.structure import _last_term

    plant = bt.make_plant("random-6x2")
    rng = np.random.default_rng(0)
    N, (n, m) = 400, plant.B.shape
    c, (s1, s2) = 0.01 * rng.standard_normal(n), 0.05 * rng.standard_normal((2, n))
    x, v, u = np.zeros((n, N + 1)), rng.uniform(-1, 1, (m, N)), np.zeros((m, N))
    for k in range(N):
        u[:, k] = plant.F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = plant.A @ x[:, k] + plant.B @ u[:, k] + c + s1 * (k >= 120) + s2 * (k >= 260)
    stats = []
    for S in (np.ones(n), np.logspace(-3, 3, n)):
        Xs = S[:, None] * x
        wqr = WindowQR(Xs, u).with_curve(Xs, u)
        stats.append([_last_term(Xs, u, wqr, t, 1e-3)[0]
                      for t in (("1",), ("1", "t"), ("1", "t", "t2"))])
    assert np.all(np.isfinite(stats)) and np.all(np.asarray(stats) > 0)
    np.testing.assert_allclose(stats[0], stats[1], rtol=1e-6)


def true_constant(n=4, step=0.05, seed=0):
    """``(c, c_s)`` of :func:`stepping_case` (its first draws)."""
    rng = np.random.default_rng(seed)
    return 0.01 * rng.standard_normal(n), step * rng.standard_normal(n)


@pytest.mark.parametrize("method", ["ls", "tls", "two-step", "iv", "eiv", "auto"])
def test_offset_auto_fits_a_load_step(method):
    """Noiseless affine data with a load step at k = 132 (session 15): ``offset="auto"`` fits
    the step with the constant (``IdentityProblem.steps``), the true closed loop has the target
    poles to 1e-9 (with the step left in the residual: 0.1-0.3), and ``p.c`` is the constant
    at the end of the window, ``c + c_s``."""
    plant, _, traj = stepping_case(kb=132, step=0.1, seed=1)
    p = place(traj, plant.poles, method=method)
    assert p.ok and bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] < 1e-9
    assert "1 step(s) of the constant fitted" in p.info["offset"] and "k = 132 " in p.info[
        "offset"]
    c, cs = true_constant(step=0.1, seed=1)
    np.testing.assert_allclose(p.c, c + cs, rtol=1e-7, atol=1e-10)
    assert p.summary()["offset_decision"] == p.info["offset"]  # what `ddpp place --json` prints


def test_offset_auto_fits_no_step_where_there_is_none():
    """Without a step nothing is fitted (the problem has no steps, the message no step)."""
    plant, _, traj = stepping_case(step=0.0, meas=1e-3)
    p = place(traj, plant.poles, method="ls")
    assert "step" not in p.info["offset"]


def test_eiv_fits_a_load_step_under_measurement_noise_with_both_backends():
    """eiv's model of the raw window takes the steps as known regressors (session 16): with
    meas 1e-3 and a load step of 0.1 at k = 132 both backends fit it, agree (F to 1e-6
    relative, the optimum is the same) and the true pole error is at the noise's scale (4e-4;
    eiv without the step, before: `suspect`, 'the constant steps at k = 13x'); ``p.c`` is the
    constant at the window's end to the noise's scale."""
    plant, _, traj = stepping_case(kb=132, step=0.1, seed=1, meas=1e-3)
    ps = [place(traj, plant.poles, method="eiv", noise_std=[1e-3] * 4, backend=b)
          for b in ("structured", "casadi")]
    for p in ps:
        assert p.ok and "1 step(s) of the constant fitted" in p.info["offset"]
        assert "the constant steps" not in p.message
        assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] < 2e-3
    np.testing.assert_allclose(ps[0].F, ps[1].F, rtol=1e-6)
    c, cs = true_constant(step=0.1, seed=1)
    np.testing.assert_allclose(ps[0].c, c + cs, atol=3e-3)


def test_steps_are_centred_out_with_a_prefilter_too():
    """The identity with a step and the FIR prefilter (3.11) on noiseless data: the filtered
    step rows are projected out (a prefilter does not keep a step), so LS is exact."""
    from ddpp_opt import LS, Target
    from ddpp_opt.identity import IdentityProblem, recover, term_rows

    plant, _, traj = stepping_case(kb=150, step=0.1, seed=2)
    X0, U0 = traj.window(0, None)
    target = Target.from_poles(plant.poles, plant.m)
    for M in (None, 5):
        prob = IdentityProblem.from_window(X0, U0, target, M, offset=True, steps=(150,))
        rows = term_rows(prob.N + (M or 1) - 1, 1, (150,))
        assert rows.shape == (2, U0.shape[1]) and prob.steps == (150,)
        F = recover(LS().solve(prob).eta, target)[1]
        assert bt.evaluate_gain(plant.A, plant.B, F, plant.poles)[0] < 1e-8


def test_a_step_the_instrumental_variable_fit_does_not_confirm_is_not_fitted():
    """The unseen battery's quadruple tank under measurement noise 3e-2 (seed 1): the
    least-squares model's bias (slow plant, strong noise) trips the least-squares step test;
    fitting that step took ls from 0.098 to 0.23 and tls to 25. The instrumental-variable fit
    (:func:`ddpp_opt.structure.iv_confirmed`) does not confirm it, so none is fitted: the gain
    is the one of the same offset level without steps."""
    spec = bt.load_spec("formulations/real-plants-unseen.toml")
    plant = next(p for p in spec.plants if p.name == "quadruple-tank")
    cond = next(c for c in spec.conditions if c.name == "meas-3e-2")
    case = bt.make_case(plant, cond, 1, burn_in=spec.burn_in)
    p = place(case.traj, case.poles, method="ls")
    assert "the constant steps at" in p.info["offset"]
    assert "confirms no step: none fitted" in p.info["offset"]
    q = place(case.traj, case.poles, method="ls", offset=p.offset)
    np.testing.assert_array_equal(p.F, q.F)


def test_iv_confirmed_is_the_explicit_two_stage_wald_statistic():
    """:func:`structure.iv_confirmed` against the explicit two-stage least squares with
    regressors ``[x u 1 s]`` and instruments ``[v x(k-1) u(k-1) 1 s]`` (rows k >= 1, s the
    step ``[k >= kb]``): the step is confirmed exactly when ``s^T Sigma^-1 s / (G^-1)_ss``
    exceeds the chi2(n) limit at LEVEL, here for a real load step (0.05 of the constant's
    scale) and not for no step."""
    from scipy.special import chdtri

    from ddpp_opt.structure import LEVEL, iv_confirmed

    for step, want in ((0.05, (1,)), (0.0, ())):
        _, _, traj = stepping_case(step=step, kb=170, meas=1e-3, seed=3)
        X0, U0, V0 = traj.x, traj.u, traj.v
        w = WindowQR(X0, U0, V0).with_step(X0, U0, V0, 170)
        k = np.arange(1, U0.shape[1])
        s = (k >= 170).astype(float)[:, None]
        one = np.ones((k.size, 1))
        Phi = np.hstack([X0[:, k].T, U0[:, k].T, one, s])
        Z = np.hstack([V0[:, k].T, X0[:, k - 1].T, U0[:, k - 1].T, one, s])
        Pz = Z @ np.linalg.lstsq(Z, Phi, rcond=None)[0]
        theta = np.linalg.lstsq(Pz, X0[:, k + 1].T, rcond=None)[0]
        E = X0[:, k + 1].T - Phi @ theta
        Sigma = E.T @ E / (k.size - Phi.shape[1])
        g = np.linalg.inv(Pz.T @ Pz)[-1, -1]
        stat = theta[-1] @ np.linalg.solve(Sigma, theta[-1]) / g
        assert (stat > chdtri(4, LEVEL)) == bool(want)
        assert iv_confirmed(X0, U0, V0, w, ("1", "s1")) == want


def test_two_step_on_a_problem_with_steps_and_no_window_factor():
    """``IdentityProblem.from_window(..., steps=...)`` without a shared window factor: the
    window's LS fit builds one with the step columns (the review of session 15: KeyError 's1'),
    and two-step recovers the noiseless gain."""
    from ddpp_opt import Target
    from ddpp_opt.identity import IdentityProblem
    from ddpp_opt.regression import resolve

    plant, _, traj = stepping_case(kb=97, step=0.1, seed=4)
    X0, U0 = traj.window(0, None)
    prob = IdentityProblem.from_window(X0, U0, Target.from_poles(plant.poles, plant.m),
                                       offset=True, steps=(97,))
    assert evidence.window_ls(prob).s is not None
    sol = resolve("two-step", {}).solve(prob)
    assert bt.evaluate_gain(plant.A, plant.B, sol.F, plant.poles)[0] < 1e-9


@pytest.mark.parametrize("kb", [35, 213, 231])
def test_a_step_just_outside_the_trimmed_range_is_found_at_its_sample(kb):
    """The candidates lie in [0.15 N, 0.85 N] (36 ... 204 for N = 240); a step outside them is
    refined beyond the grid's end to its own sample, not put at the end (0.05-0.19 off, some
    `optimal`, before), and the noiseless gain is exact."""
    plant, _, traj = stepping_case(N=240, kb=kb, step=0.1, seed=1)
    p = place(traj, plant.poles, method="two-step")
    assert f"k = {kb} " in p.info["offset"]
    assert bt.evaluate_gain(plant.A, plant.B, p.F, plant.poles)[0] < 1e-9


def test_the_constant_test_is_finite_when_a_step_is_the_only_residual():
    """Noiseless data with a constant and a step (the review of session 15): the residual of
    the fit with the constant alone is the step, a rank-1 covariance, which gave a NaN
    statistic and "not fitted"; with the relative floor the constant is found."""
    _, _, traj = stepping_case(kb=120, step=0.05)
    X0, U0 = traj.window(0, None)
    has_c, stat = evidence.offset_test(X0, U0)
    assert has_c and np.isfinite(stat)


def test_the_constant_and_step_tests_do_not_depend_on_the_units():
    """The relative floors of the covariance are per channel: with the states in units
    1e-4 ... 1e4 (the hold-out 2 battery's odd units) the constant test's statistic and the
    step found are those of the unscaled window (a floor relative to the trace, the first
    version, changed two windows' decisions there)."""
    from ddpp_opt.structure import offset_step

    for meas in (0.0, 1e-3):
        _, _, traj = stepping_case(kb=150, step=0.05, meas=meas, seed=5)
        X0, U0 = traj.window(0, None)
        S = np.array([1e-4, 1e4, 1e2, 1e-2])[:, None]
        a, b = evidence.offset_test(X0, U0), evidence.offset_test(S * X0, U0)
        assert a[0] == b[0] and b[1] == pytest.approx(a[1], rel=1e-6)
        sa = offset_step(X0, U0, None, WindowQR(X0, U0), ("1", "t"))
        sb = offset_step(S * X0, U0, None, WindowQR(S * X0, U0), ("1", "t"))
        assert sa is not None and sb is not None and sa[1] == sb[1] == 150
