"""Generated C of the sliding-window variants (issue 15, ``window-tls``): the SX building blocks
against LAPACK and the Python parts, and the compiled step against the Python estimator.

The C is built with the system compiler and loaded with ctypes; the tests that need it are
skipped with a clear message when no compiler exists.
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from problems import tls_window
from scipy.linalg import lapack

from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.online import OnlineEstimator

ca = pytest.importorskip("casadi")

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "formulations" / "chapter-4-online.toml"
RECOMMENDED = "sliding-window TLS (recommended), noisy"
RUNS = (RECOMMENDED, "sliding-window TLS, noisy, 1% dropped samples",
        "sliding-window TLS, noisy, sensor burst at 10 s")
FAST = ("-O1", "-std=c99", "-shared", "-fPIC")


def _up(v, q):
    R = np.zeros((q, q))
    R[np.triu_indices(q)] = np.asarray(v).ravel()
    return R


def _pk(R):
    return R[np.triu_indices(R.shape[0])]


def _positive(R):
    """R with its rows signed so that the diagonal is >= 0 (the generated factors' form)."""
    R = np.triu(R)
    return np.where(np.diag(R)[:, None] < 0, -R, R)


def _recommended():
    from ddpp_opt.codegen import estimator_of

    return estimator_of(SPEC, RECOMMENDED)


# ---- the SX building blocks (no compiler) ----

def test_row_additions_and_merges_give_lapacks_factor():
    from ddpp_opt.codegen import window as W

    q = 9
    add, merge = W.rowadd_function(q, "add"), W.merge_function(q, "merge")
    rng = np.random.default_rng(0)
    Z = rng.standard_normal((40, q)) * 10.0 ** rng.uniform(-3, 3, q)
    R1, R2 = np.zeros(W.packed(q)), np.zeros(W.packed(q))
    for z in Z[:25]:
        R1 = np.array(add(R1, z, 1.0)).ravel()
    for z in Z[25:]:
        R2 = np.array(add(R2, z, 1.0)).ravel()
    R = _up(merge(R1, R2), q)
    ref = _positive(lapack.dgeqrf(Z)[0][:q])
    assert np.allclose(R, ref, rtol=1e-12, atol=1e-13 * np.abs(ref).max())
    # the history model's weighting: qr([s R; z])
    Rw = _up(add(_pk(ref), Z[0], 0.5), q)
    assert np.allclose(Rw.T @ Rw, 0.25 * Z.T @ Z + np.outer(Z[0], Z[0]), rtol=1e-12,
                       atol=1e-12 * np.abs(Z.T @ Z).max())


def _dtrcon(fs, R, inv, norm):
    """The template's dlacn2 loop (window_c._solve) over the SX pieces, in Python."""
    rsolve, rtsolve, signs, pick, end = fs
    p = inv.size

    def ev(f, *a):
        return [np.array(v).ravel() for v in f(*a)] if f.n_out() > 1 else \
            np.array(f(*a)).ravel()

    y = ev(rsolve, R, inv, np.full(p, 1.0 / p))
    est, isgn, _ = ev(signs, y, np.zeros(p), 0.0)
    j, _ = ev(pick, ev(rtsolve, R, inv, isgn), 0.0)
    products = 2
    for it in range(2, 6):
        y = ev(rsolve, R, inv, np.eye(p)[int(j[0])])
        est, sg, stop = ev(signs, y, isgn, est)
        products += 1
        if stop[0]:
            break
        isgn = sg
        z = ev(rtsolve, R, inv, isgn)
        products += 1
        j, more = ev(pick, z, z[int(j[0])])
        if not more[0] or it == 5:
            break
    alt = np.array([(-1.0) ** i * (1 + i / (p - 1)) for i in range(p)])
    return float(ev(end, ev(rsolve, R, inv, alt), est, norm)[0]), products + 1


def test_factor_of_x_u_its_dtrcon_and_the_ls_solution_are_lapacks():
    from ddpp_opt.codegen import window as W
    from ddpp_opt.codegen.window_template import definition

    est = _recommended()
    d = definition(est)
    ls, fs = W.ls_function(d, "ls"), W.dtrcon_functions(d.p, "t")
    perm = W.window_order(d.n, d.m)
    rng = np.random.default_rng(1)
    for t in range(10):
        Z = rng.standard_normal((200, d.q))
        if t % 2:  # nearly dependent columns: conditions up to ~1e8
            Z[:, d.n + d.m:] = Z[:, :d.n] @ rng.standard_normal((d.n, d.n)) + 1e-7 * Z[:, 5:]
        Rz = _positive(lapack.dgeqrf(Z[:, perm])[0][:d.q])
        norm, inv, eta, R = (np.array(v).ravel() for v in ls(_pk(Rz)))
        XU = (Z @ d.L).reshape(-1, d.p + 1)
        ref = _positive(lapack.dgeqrf(XU)[0][: d.p + 1])
        Ru = _up(R, d.p + 1)
        scale = np.abs(ref).max()
        assert np.abs(Ru.T @ Ru - ref.T @ ref).max() <= 1e-13 * scale ** 2
        assert np.abs(Ru - ref).max() <= (1e-12 if t % 2 == 0 else 1e-8) * scale
        assert norm[0] == pytest.approx(np.abs(ref[:-1, :-1]).sum(axis=0).max(), rel=1e-12)
        rcond, products = _dtrcon(fs, R, inv, norm[0])
        assert rcond == pytest.approx(lapack.dtrcon(ref[:-1, :-1], norm="1")[0], rel=1e-8)
        assert 4 <= products <= 11
        sol = np.linalg.lstsq(XU[:, :-1], XU[:, -1], rcond=None)[0]
        assert np.allclose(eta, sol, rtol=0, atol=1e-6 * np.abs(sol).max())


@pytest.mark.parametrize("warm", [False, True])
def test_tls_iteration_loop_is_the_python_solvers(warm):
    """The template's loop over NAME_tls_iter (run here in Python) equals TLSSolver.refine
    and the smallest right singular vector of LAPACK's SVD."""
    from ddpp_opt.codegen import window as W
    from ddpp_opt.codegen.window_template import definition
    from ddpp_opt.online.solve import TLSSolver

    d = definition(_recommended())
    p = d.p
    start, step, end = W.tls_functions(d, "t")
    rng = np.random.default_rng(5)
    for _ in range(5):
        XU, R, eta_ls = tls_window(rng, 300, p)
        solver = TLSSolver(p, 1e10)
        v = np.append(eta_ls, -1.0)
        if warm:
            solver.refine(R, eta_ls)
            v = solver.w + 1e-6 * rng.standard_normal(p + 1)
            solver.w = v.copy()
        ref = solver.refine(R, eta_ls)
        w = np.array(start(v)).ravel()
        for _ in range(3 if warm else 50):
            y, bad, conv = step(_pk(R), w)
            assert float(bad) == 0
            w = np.array(y).ravel()
            if float(conv):
                break
        eta, none = end(w)
        assert float(none) == 0
        assert np.allclose(np.array(eta).ravel(), ref, rtol=1e-10, atol=1e-12)
        sv = np.linalg.svd(XU)[2][-1]
        assert np.allclose(np.array(eta).ravel(), sv[:p] / -sv[p], rtol=1e-7, atol=1e-9)


def test_history_fit_and_gate_are_the_python_parts():
    from ddpp_opt.codegen import window as W
    from ddpp_opt.online.safeguards import HistoryModel, InnovationGate

    n, m, q = 4, 1, 9
    add, fit = W.rowadd_function(q, "add"), W.history_fit_function(n, m, "fit")
    gate = W.gate_function(n, 6.0, "gate")
    hist, g = HistoryModel(n, m, 0, 0.995), InnovationGate(n, 6.0)
    rng = np.random.default_rng(2)
    Rh = np.zeros(W.packed(q))
    s2, count, run = np.zeros(n), 0.0, 0.0
    outliers = longest = 0
    for k in range(160):
        z = rng.standard_normal(q)
        hist.add(z)
        Rh = np.array(add(Rh, z, np.sqrt(0.995))).ravel()
        if k + 1 <= 100 or (k + 1 - 100) % 10 == 0:
            ok, theta = fit(Rh)
            assert bool(float(ok)) == (hist.theta is not None) == (k + 1 >= n + m)
            if hist.theta is not None:
                assert np.allclose(np.array(theta).reshape(n + m, n), hist.theta, rtol=1e-9,
                                   atol=1e-12)
        x, x_hat = rng.standard_normal(n), rng.standard_normal(n) * 0.1
        if k % 9 == 0:
            x[k % n] += 100.0  # an outlier
        if 40 <= k < 150:  # a sensor fault: 110 outliers in a row, then the gate restarts
            x += 1e4
        out, s2, count, run = (np.array(v).ravel() for v in gate(s2, count, run, x, x_hat))
        assert bool(out[0]) == g.outlier(x, x_hat)
        assert np.allclose(s2, g._s2, rtol=1e-14) and count[0] == g._count and run[0] == g._run
        outliers += int(out[0])
        longest = max(longest, int(run[0]))
    assert outliers >= 50 and longest == 100  # (100 in a row: the gate restarted)


def test_stability_test_and_radius_agree_with_dgeev():
    """The Schur-Cohn test of the characteristic polynomial (Faddeev-LeVerrier) decides
    rho < r as dgeev's eigenvalues do; the bisection gives the radius to 1e-9. (Distinct
    eigenvalues: a k-fold one is known to eps^(1/k) only from the polynomial.)"""
    from ddpp_opt.codegen import window as W
    from ddpp_opt.online.safeguards import spectral_radius2

    n, m = 4, 1
    inside, radius = W.inside_function(n, m, "in"), W.radius_function(n, m, "rad")
    rng = np.random.default_rng(3)
    for t in range(300):
        theta = rng.standard_normal((n + m) * n) * 0.5
        F = rng.standard_normal(m * n) * 0.3
        if t % 3 == 0:  # clustered eigenvalues, as the closed loops of the robot (2.11)
            r = 0.9 + 0.1 * rng.uniform(-1, 1)
            M = np.diag([0.8, r, 0.0, 0.0])
            M[2:, 2:] = [[0.9, 0.05], [-0.05, 0.9]]
            Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
            theta = np.vstack([(Q @ M @ Q.T).T, np.zeros((m, n))]).ravel()
        Th = theta.reshape(n + m, n)
        r2 = spectral_radius2(Th[:n] + F.reshape(m, n).T @ Th[n:])
        assert float(radius(theta, F)) == pytest.approx(np.sqrt(r2), rel=1e-9)
        for r in (0.98, np.sqrt(r2) * (1 + 1e-7), np.sqrt(r2) * (1 - 1e-7)):
            assert bool(float(inside(theta, F, r))) == (r2 < r * r)


def test_generate_rejects_what_it_cannot_generate(tmp_path):
    from ddpp_opt.codegen import generate

    t = [0.5, 0.6]
    with pytest.raises(InvalidParameterError, match="prefilter"):
        generate(OnlineEstimator(t, "window-tls", window=20, prefilter=3), tmp_path)
    with pytest.raises(InvalidParameterError, match="offset"):
        generate(OnlineEstimator(t, "window-tls", window=20, offset=True), tmp_path)
    with pytest.raises(InvalidParameterError, match="block"):
        generate(OnlineEstimator(t, "window-tls", window=20), tmp_path, block=3)
    with pytest.raises(InvalidParameterError, match="block"):
        generate(OnlineEstimator(t, "window-tls", window=20), tmp_path, block=20)
    with pytest.raises(InvalidParameterError, match="order, statistic"):
        generate(OnlineEstimator(t, "window-tls", window=20), tmp_path, order="sparse")
    with pytest.raises(InvalidParameterError, match="block"):
        generate(OnlineEstimator(t, "algorithm1"), tmp_path, block=2)
    with pytest.raises(InvalidParameterError, match="forgetting-tls"):
        generate(OnlineEstimator(t, "forgetting-tls"), tmp_path)


def test_cli_codegen_window_json(tmp_path):
    import json
    import sys

    out = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "codegen", str(SPEC), "--out",
                          str(tmp_path), "--run", RECOMMENDED, "--block", "40", "--json"],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert (d["variant"], d["window"], d["n"]) == ("window-tls", 200, 4)
    assert Path(d["source"]).is_file() and "blocks of 40" in Path(d["header"]).read_text()
    bad = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "codegen", str(SPEC), "--out",
                          str(tmp_path), "--run", RECOMMENDED, "--block", "7", "--json"],
                         capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "block" in json.loads(bad.stdout)["error"]


def test_default_block():
    from ddpp_opt.codegen.window_template import default_block

    assert [default_block(N) for N in (200, 100, 12, 7, 6, 5)] == [50, 25, 3, 1, 3, 1]


# ---- the compiled step ----

def _build(est, out, flags=FAST, **options):
    from ddpp_opt.codegen import generate
    from ddpp_opt.codegen.harness import compile_shared, find_compiler
    from ddpp_opt.codegen.window_harness import CWindowStep

    if find_compiler() is None:
        pytest.skip("no C compiler (gcc/cc or $CC) on this machine: the generated C is not built")
    code = generate(est, out, **options)
    return code, CWindowStep(code, compile_shared(code, flags=flags))


@pytest.fixture(scope="module")
def recommended(tmp_path_factory):
    """The spec's recommended run: estimator, generated code, compiled step (-O2, as shipped),
    and the Python closed loops of the three window-tls runs."""
    from ddpp_opt.codegen.harness import CFLAGS
    from ddpp_opt.codegen.replay import chapter4_runs

    est = _recommended()
    code, step = _build(est, tmp_path_factory.mktemp("wtls"), flags=CFLAGS)
    return est, code, step, {d["label"]: d for d in chapter4_runs(SPEC, RUNS)}


def test_generated_code_is_c99_with_math_h_only(recommended):
    from ddpp_opt.codegen.harness import find_compiler

    _, code, _, _ = recommended
    src = code.source.read_text()
    includes = {line.split()[1] for line in src.splitlines() if line.startswith("#include")}
    assert includes == {f'"{code.name}.h"', "<math.h>"}
    assert "malloc" not in src
    mutable = [line for line in src.splitlines() if line.strip().startswith("static ")
               and "(" not in line and " const " not in f" {line} "]
    assert mutable == []  # no static mutable data: one state struct per instance
    res = subprocess.run([find_compiler(), "-std=c99", "-pedantic", "-Werror", "-fsyntax-only",
                          str(code.source)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[:2000]


def test_state_size_is_what_generate_reports(recommended):
    _, code, step, _ = recommended
    assert step.state_size == code.state_bytes == 8 * (step._buf.size)
    assert f"#define DDPP_STEP_STATE_BYTES {code.state_bytes}" in code.header.read_text()
    assert (code.variant, code.window) == ("window-tls", 200)


@pytest.mark.parametrize("label", RUNS)
def test_c_step_equals_python_at_every_step(recommended, label):
    """The chapter-4 window-tls runs (noisy; dropped samples; a sensor burst): the same gains
    to 1e-6 relative and the same holds at every step (none of the statistics lies within
    1e-6 of its threshold here, the closest is the check's rho_new / rho_now, ~1.8e-7 away
    where both decide alike)."""
    from ddpp_opt.codegen.window_harness import compare

    est, _, step, runs = recommended
    r = compare(step, est, runs[label])
    assert r["steps"] == 2000 and r["max_rel_F"] <= 1e-6
    assert r["hold_mismatches"] == []
    assert r["holds"].get("unstable", 0) >= 1
    assert r["min_rel_distance_cond"] > 1e-6 and r["max_rel_cond"] <= 1e-6
    if "burst" in label:
        assert r["holds"]["outlier"] > 10
    if "dropped" in label:
        assert r["holds"]["nonfinite"] > 10


def test_condition_statistic_equals_pythons_on_other_data(recommended):
    """Off the chapter-4 runs (a random stable plant, open loop, windows conditioned 1e4 ...
    1e17): wherever a hold decision can turn on it (Python's statistic <= 10 cond_max), the C
    step's dtrcon statistic equals the Python estimator's to 1e-6, because both take it on the
    factor with a nonnegative diagonal (online/solve.LSSolver; without that normalization they
    differed by 27 % here); and the holds agree at every step."""
    from ddpp_opt.codegen.window_harness import _options
    from ddpp_opt.codegen.window_template import WINDOW_STATUS_NAMES

    est0, _, step, _ = recommended
    est = OnlineEstimator(est0.target, est0.variant, **_options(est0))
    rng = np.random.default_rng(3)
    A = np.diag([0.95, 0.9, 0.8, 0.5]) + 0.05 * rng.standard_normal((4, 4))
    B = rng.standard_normal(4)
    K = 700
    x, u = np.zeros((4, K)), rng.uniform(-1, 1, (1, K))
    for k in range(K - 1):
        x[:, k + 1] = A @ x[:, k] + B * u[0, k] + 1e-3 * rng.standard_normal(4)
    x += 1e-4 * rng.standard_normal(x.shape)
    step.reset()
    worst, compared = 0.0, 0
    for k in range(K):
        s = est.update(x[:, k], u[:, k - 1] if k else None)
        status, _ = step.step(x[:, k], u[:, k - 1] if k else None)
        assert WINDOW_STATUS_NAMES[status] == s.reason, k
        if np.isfinite(s.cond) and s.cond <= 10 * est.cond_max:
            worst, compared = max(worst, abs(step.cond / s.cond - 1)), compared + 1
    assert compared >= 200 and worst <= 1e-6, (compared, worst)


def test_stack_variant_equals_python_too(recommended, tmp_path):
    """``static_work=False``: the intermediates on the stack, a smaller state, the same
    replay of the recommended run."""
    from ddpp_opt.codegen.window_harness import compare

    est, code, _, runs = recommended
    small, step = _build(est, tmp_path, static_work=False)
    assert small.state_bytes < code.state_bytes and small.stack_doubles > 0
    r = compare(step, est, runs[RECOMMENDED])
    assert r["max_rel_F"] <= 1e-6 and r["hold_mismatches"] == []


def test_c_step_in_the_closed_loop_keeps_the_robot_upright(recommended):
    """The recommended noisy run with the compiled step in the loop of the nonlinear robot:
    the figures of ``ddpp online`` (its ``summarize``) equal the Python run's."""
    from ddpp_opt.codegen.window_harness import CWindowEstimator
    from ddpp_opt.metrics import tracking_errors
    from ddpp_opt.online import load_spec
    from ddpp_opt.online.spec import summarize
    from ddpp_opt.regression.two_step import ideal_gain
    from ddpp_opt.simulate import run_online

    est, _, step, runs = recommended
    d = runs[RECOMMENDED]
    spec = load_spec(SPEC)
    _, A, B, h, states = spec.plant.build()
    poles = list(spec.experiment.poles)
    F0 = ideal_gain(A, B, poles)
    cest = CWindowEstimator(est, step)
    run = run_online(d["plant"], cest, d["v"], d["x0"], noise=d["noise"], x_max=1e6)
    py = d["run"]
    ideal = run_online(d["plant"], None, d["v"], d["x0"], noise=d["noise"], F=F0, x_max=1e6)
    got, ref = (summarize(r, ideal, tracking_errors(r, A, B, F0, poles), F0, states, h)
                for r in (run, py))
    assert run.diverged_k is None and got["steps"] == 2000 and got["nonfinite"] == 0
    assert got["held"] == ref["held"] and got["updates"] == ref["updates"]
    assert got["first_update_k"] == ref["first_update_k"] == 5
    for key in ("max_tilt_deg", "state_rms_last", "rho_true_max_settled",
                "final_F_rel_error"):
        assert got[key] == pytest.approx(ref[key], rel=1e-6), key
    assert got["max_tilt_deg"] < 10  # upright (the initial tilt is 6 deg)
    assert cest.hold_counts == d["estimator"].hold_counts
    assert np.abs(run.x[:, -1] - py.x[:, -1]).max() < 1e-8


_PLANTS = {
    1: (np.array([[1.02, 0.1, 0.0], [0.0, 0.95, 0.1], [0.05, 0.0, 0.9]]),
        np.array([[0.0], [0.0], [1.0]]), [0.5, 0.6, 0.7]),
    2: (np.array([[1.05, 0.1], [0.0, 0.9]]), np.array([[1.0, 0.0], [0.2, 1.0]]), [0.5, 0.6]),
}


@pytest.mark.parametrize("variant,check,gate,block,m", [
    ("window-tls", "previous", None, 3, 1), ("window-tls", "history", 6.0, 6, 1),
    ("window-ls", "none", None, 4, 1), ("window-tls", "none", 3.0, 1, 1),
    ("window-tls", "history", 6.0, 4, 2)])
def test_small_windows_and_other_options_equal_python(tmp_path, variant, check, gate, block,
                                                       m):
    """Linear plants (n = 3, m = 1 and n = 2, m = 2), window 12, other block lengths, checks
    and gates, window-ls: the same gains (1e-7) and statuses over 400 samples (many windows
    and blocks), and the same predicted state for dropped samples."""
    from ddpp_opt.codegen.window_template import WINDOW_STATUS_NAMES

    rng = np.random.default_rng(block)
    A, B, poles = _PLANTS[m]
    n = A.shape[0]
    kw = {"window": 12, "check": check, "gate": gate, "m": m}
    est = OnlineEstimator(poles, variant, **kw)
    _, step = _build(OnlineEstimator(poles, variant, **kw), tmp_path, block=block)
    x, u, statuses = np.zeros(n), None, set()
    for k in range(400):
        meas = x + 1e-4 * rng.standard_normal(n)
        if k % 37 == 20:
            meas[0] = np.nan
        s = est.update(meas, u)
        status, F = step.step(meas, u)
        statuses.add(s.reason)
        assert WINDOW_STATUS_NAMES[status] == s.reason, k
        assert np.abs(F - s.F).max() <= 1e-7 * max(np.abs(s.F).max(), 1e-300)
        assert np.allclose(step.x_fb, s.x, rtol=1e-7, atol=1e-12)
        u = s.F @ s.x + rng.uniform(-1, 1, m)
        x = A @ x + B @ u
    assert est.updates > 30 and "nonfinite" in statuses
    if gate == 3.0:  # a tight gate: many outliers
        assert est.hold_counts["outlier"] > 30


def test_long_run_does_not_drift(recommended):
    """10,000 samples of the robot's linearization under its ideal gain (noise 0.4e-6): the
    C gains stay within 1e-6 of the Python ones to the end (the window's factor is rebuilt
    from its own rows, no downdating)."""
    from ddpp_opt.online import load_spec
    from ddpp_opt.regression.two_step import ideal_gain
    from ddpp_opt.simulate import measurement_noise

    est0, _, step, _ = recommended
    spec = load_spec(SPEC)
    _, A, B, _, _ = spec.plant.build()
    rng = np.random.default_rng(7)
    F0 = ideal_gain(A, B, list(spec.experiment.poles))
    K = 10_000
    eps = measurement_noise(4, K, [4e-7, 4e-7, 0, 0], rng=rng)
    est = OnlineEstimator(list(est0.target.poles), "window-tls")
    step.reset()
    x, u, worst = np.array([0.0, np.deg2rad(1.0), 0.0, 0.0]), None, np.zeros(K)
    for k in range(K):
        meas = x + eps[:, k]
        s = est.update(meas, u)
        _, F = step.step(meas, u)
        worst[k] = np.abs(F - s.F).max() / max(np.abs(s.F).max(), 1e-300)
        u = F0 @ meas + rng.uniform(-0.05, 0.05, 1)
        x = A @ x + B @ u
    assert est.updates > 9000
    assert worst.max() <= 1e-6 and worst[-2000:].max() <= 10 * max(worst[:2000].max(), 1e-12)


_WILD = st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0])
_SAMPLE = st.one_of(st.floats(-10, 10), _WILD)


@settings(max_examples=150, deadline=None, suppress_health_check=[
    HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.lists(_SAMPLE, min_size=4, max_size=4), _SAMPLE), min_size=1,
                max_size=40), st.booleans())
def test_fuzzed_inputs_never_give_a_nonfinite_gain(recommended, samples, filled):
    """NaN, inf, 1e300 anywhere in x or u (from the start, or after 260 samples of the
    recommended run: a full window, blocks and history): the gain of the C step stays finite
    (as the Python estimator's), and it holds for the same reasons."""
    from ddpp_opt.codegen.window_template import WINDOW_STATUS_NAMES

    est0, _, step, runs = recommended
    est = OnlineEstimator(list(est0.target.poles), "window-tls")
    step.reset()
    run = runs[RECOMMENDED]["run"]
    prefix = [(run.x_meas[:, k], run.u[:, k - 1] if k else np.zeros(1))
              for k in range(260 if filled else 0)]
    for x, u in prefix + [(np.array(x), np.array([u])) for x, u in samples]:
        status, F = step.step(x, u)
        with np.errstate(all="ignore"):
            s = est.update(x, u)
        assert np.isfinite(F).all() and np.isfinite(s.F).all()
        assert WINDOW_STATUS_NAMES[status] == s.reason
