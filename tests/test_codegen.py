"""Generated C code of the online step (issue 15): the compiled C against the Python estimator.

The C is built with the system compiler (``gcc -O2 -std=c99 -shared -fPIC``) and loaded with
ctypes; every test that needs it is skipped with a clear message when no compiler exists.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.online import OnlineEstimator

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "formulations" / "chapter-4-online.toml"
EPS = np.finfo(float).eps


def _compiler():
    from ddpp_opt.codegen.harness import find_compiler

    cc = find_compiler()
    if cc is None:
        pytest.skip("no C compiler (gcc/cc or $CC) on this machine: the generated C is not built")
    return cc


def _build(est, out, name="ddpp_step", **options):
    from ddpp_opt.codegen import generate
    from ddpp_opt.codegen.harness import CStep, compile_shared

    _compiler()
    code = generate(est, out, name=name, **options)
    return code, CStep(code, compile_shared(code))


@pytest.fixture(scope="module")
def chapter4(tmp_path_factory):
    """The spec's Algorithm-1 estimator, its generated code and the compiled step."""
    from ddpp_opt.codegen import estimator_of

    est = estimator_of(SPEC)
    code, step = _build(est, tmp_path_factory.mktemp("c4"))
    return est, code, step


ROUNDING = 100.0
"""Bound on ``|F_C - F_py| / (|F_py| cond eps)`` at every step (``compare``'s
``max_rel_F_cond``): two backward-stable solves of the same window differ by rounding times
its condition number. Measured 0.4-3.6 (AMD EPYC, OpenBLAS Haswell kernels), where the plain
1e-6 of the first version failed on the dense solve (1.5e-6 on an ill-conditioned window)."""


@pytest.fixture(scope="module")
def chapter4_runs():
    from ddpp_opt.codegen.replay import chapter4_runs

    return chapter4_runs(SPEC, labels=("Algorithm 1, noise-free (Figs. 4.2-4.3)",
                                       "Algorithm 1, noisy (Figs. 4.4-4.5)"))


def test_import_of_codegen_does_not_import_casadi():
    code = ("import sys, ddpp_opt, ddpp_opt.codegen, ddpp_opt.codegen.harness; "
            "print('casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout.strip()
    assert out == "False"


def test_generate_rejects_what_it_cannot_generate(tmp_path):
    from ddpp_opt.codegen import generate

    with pytest.raises(InvalidParameterError, match="variant 'forgetting-tls'"):
        generate(OnlineEstimator([0.5, 0.6], "forgetting-tls"), tmp_path)
    with pytest.raises(InvalidParameterError, match="offset=True"):
        generate(OnlineEstimator([0.5, 0.6], "algorithm1", offset=True), tmp_path)
    with pytest.raises(InvalidParameterError, match="name"):
        generate(OnlineEstimator([0.5, 0.6], "algorithm1"), tmp_path, name="no-dash")
    with pytest.raises(InvalidParameterError, match="run: no run labelled"):
        generate(SPEC, tmp_path, run="nope")
    with pytest.raises(InvalidParameterError, match="order"):
        generate(SPEC, tmp_path, order="fast")
    with pytest.raises(InvalidParameterError, match="statistic"):
        generate(SPEC, tmp_path, statistic="svd")
    with pytest.raises(InvalidParameterError, match="method"):
        generate(SPEC, tmp_path, method="fast")
    with pytest.raises(InvalidParameterError, match="method: 'structured' needs"):
        generate(OnlineEstimator([0.5, 0.6], "algorithm1", m=2), tmp_path,
                 method="structured")
    with pytest.raises(InvalidParameterError, match="estimator_or_spec"):
        generate(42, tmp_path)


def test_generated_code_is_c99_with_math_h_only(chapter4):
    _, code, _ = chapter4
    text = code.source.read_text()
    includes = sorted({line.strip() for line in text.splitlines()
                       if line.strip().startswith("#include")})
    assert includes == ['#include "ddpp_step.h"', "#include <math.h>"]
    assert "malloc" not in text and "printf" not in text
    cc = _compiler()
    res = subprocess.run([cc, "-std=c99", "-pedantic", "-Werror=implicit-function-declaration",
                          "-fsyntax-only", str(code.source)], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_state_size_is_what_generate_reports(chapter4):
    _, code, step = chapter4
    assert step.state_size == code.state_bytes
    assert f"#define DDPP_STEP_STATE_BYTES {code.state_bytes}" in code.header.read_text()
    assert (code.n, code.m, code.window) == (4, 1, 5)


@pytest.mark.parametrize("run", [0, 1], ids=["noise-free", "noisy"])
def test_c_step_equals_python_at_every_step(chapter4, chapter4_runs, run):
    """The C step (the structured solve) fed the measurements of the Python closed loop: the
    same gain to rounding (relative, max-norm: within ROUNDING x cond eps of the window, and
    1e-5) and the same hold at every step; no statistic near a threshold. The statistic equals
    LAPACK's estimate to 1e-6 except on a few windows where the alternating test vector (in
    other coordinates) decides, all far from a threshold."""
    from ddpp_opt.codegen.replay import compare

    est, code, step = chapter4
    assert code.instructions < 7000  # the structured solve (the dense one: 30,631)
    r = compare(step, est, chapter4_runs[run])
    # the noisy loop diverges (Figs. 4.4-4.5) at a step set by rounding: k = 1206 on the
    # machines of sessions 1-9, 613 on an AMD EPYC with OpenBLAS's Haswell kernels
    assert r["steps"] >= 500
    assert r["max_rel_F_cond"] <= ROUNDING and r["max_rel_F"] <= 1e-5
    assert len(r["cond_differs"]) <= 5
    assert all(min(dp, dc) > 0.5 for _, _, dp, dc in r["cond_differs"])
    assert r["hold_mismatches"] == []
    assert r["min_rel_distance_python"] > 1e-6 and r["min_rel_distance_c"] > 1e-6
    assert r["holds"] >= 10  # the runs do hold on ill-conditioned windows


def test_dense_solve_equals_python_with_lapacks_statistic(chapter4, chapter4_runs, tmp_path):
    """``method="dense"`` (the pivoted LU of X, LAPACK's pivots; the structured solve's
    fallback): the same gain to rounding (as above), the statistic to 1e-6 and the same hold
    at every step."""
    from ddpp_opt.codegen.replay import compare

    est, _, _ = chapter4
    code, step = _build(est, tmp_path, name="dense", method="dense")
    assert code.instructions > 30000
    for data in chapter4_runs:
        r = compare(step, est, data)
        assert r["max_rel_F_cond"] <= ROUNDING and r["max_rel_F"] <= 1e-5
        assert r["max_rel_cond"] <= 1e-6
        assert r["hold_mismatches"] == [] and r["cond_differs"] == []


def test_sparse_order_and_exact_statistic_equal_python_too(chapter4, chapter4_runs, tmp_path):
    """Dense, ``order="sparse"`` (fewer instructions, other rounding) with the exact
    ``||X^-1||_1`` (never below the estimate): still 1e-6 and the same holds on these runs."""
    from ddpp_opt.codegen.replay import compare

    est, _, _ = chapter4
    sparse, step = _build(est, tmp_path, name="sparse", method="dense", order="sparse",
                          statistic="exact")
    assert sparse.instructions < 26000
    for data in chapter4_runs:
        r = compare(step, est, data)
        assert r["max_rel_F"] <= 1e-6 and r["hold_mismatches"] == []


def test_c_step_in_the_closed_loop_keeps_the_robot_upright(chapter4, chapter4_runs):
    from ddpp_opt.codegen.harness import CEstimator
    from ddpp_opt.simulate import run_online

    est, _, step = chapter4
    data = chapter4_runs[0]
    run = run_online(data["plant"], CEstimator(est, step), data["v"], data["x0"],
                     noise=data["noise"], x_max=1e6)
    py = data["run"]
    assert run.steps == py.steps == 2000 and run.first_update_k == py.first_update_k == 5
    assert run.hold_counts == py.hold_counts
    assert np.max(np.abs(run.x[1])) < np.radians(10)  # upright (tilt theta_b)
    assert np.allclose(run.x[:, -1], py.x[:, -1], atol=1e-4)


@pytest.mark.parametrize("n,m", [(2, 1), (3, 1), (2, 2)])
def test_general_sizes_equal_python(tmp_path, n, m):
    """Any n, m with a unique identity: a random linear plant, the same gains and holds."""
    from ddpp_opt.codegen.template import STATUS_NAMES

    poles = np.linspace(0.3, 0.7, n)
    est = OnlineEstimator(poles, "algorithm1", m=m)
    _, step = _build(est, tmp_path, name=f"s{n}{m}")
    rng = np.random.default_rng(n + 10 * m)
    A = 0.6 * rng.standard_normal((n, n)) / np.sqrt(n)
    B = rng.standard_normal((n, m))
    x, u, worst = rng.standard_normal(n), None, 0.0
    for k in range(60):
        s = est.update(x, u)
        status, F = step.step(x, u)
        assert STATUS_NAMES[status] == s.reason, k
        worst = max(worst, np.max(np.abs(F - s.F)) / max(np.max(np.abs(s.F)), 1e-300))
        assert np.allclose(step.x_fb, s.x)
        u = s.F @ x + rng.uniform(-1, 1, m)
        x = A @ x + B @ u
    assert est.updates > 40 and worst <= 1e-9


def test_dropped_samples_feed_back_the_prediction(chapter4):
    """NaN samples: held (nonfinite) with the state predicted by the accepted model."""
    from ddpp_opt.codegen.template import STATUS_NAMES

    est0, _, step = chapter4
    est = OnlineEstimator(list(est0.target.poles), "algorithm1")
    step.reset()
    rng = np.random.default_rng(3)
    x, u = 0.1 * rng.standard_normal(4), None
    for k in range(30):
        meas = x.copy() if k % 7 else np.full(4, np.nan)
        s = est.update(meas, u)
        status, F = step.step(meas, u)
        assert STATUS_NAMES[status] == s.reason and np.allclose(F, s.F, rtol=1e-8, atol=0)
        assert np.allclose(step.x_fb, s.x, rtol=1e-8, atol=1e-14)
        u = s.F @ s.x + rng.uniform(-0.05, 0.05, 1)
        x = 0.9 * x + np.array([0.0, 0.0, 0.0, 1.0]) * u[0]
    assert est.hold_counts["nonfinite"] >= 4


_WILD = st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0])
_SAMPLE = st.one_of(st.floats(-10, 10), _WILD)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                   HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.lists(_SAMPLE, min_size=4, max_size=4), _SAMPLE), min_size=1,
                max_size=40))
def test_fuzzed_inputs_never_give_a_nonfinite_gain(chapter4, samples):
    """NaN, inf, 1e300 anywhere in x or u: the gain stays finite (as the Python estimator's)
    and the C holds for the same reasons."""
    from ddpp_opt.codegen.template import STATUS_NAMES

    est0, _, step = chapter4
    est = OnlineEstimator(list(est0.target.poles), "algorithm1")
    step.reset()
    for x, u in samples:
        status, F = step.step(np.array(x), np.array([u]))
        with np.errstate(all="ignore"):  # (the Python estimator's x'x overflows too)
            s = est.update(np.array(x), np.array([u]))
        assert np.isfinite(F).all() and np.isfinite(s.F).all()
        assert STATUS_NAMES[status] == s.reason


def test_cli_codegen_json(tmp_path):
    out = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "codegen", str(SPEC), "--out",
                          str(tmp_path), "--name", "robot", "--json"], capture_output=True,
                         text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert (d["n"], d["m"], d["window"], d["variant"]) == (4, 1, 5, "algorithm1")
    assert Path(d["source"]).is_file() and Path(d["header"]).name == "robot.h"
    assert d["state_bytes"] > 0 and d["stack_doubles"] == 0
    small = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "codegen", str(SPEC), "--out",
                            str(tmp_path), "--stack", "--method", "dense", "--order", "sparse",
                            "--statistic", "exact", "--json"], capture_output=True, text=True,
                           cwd=ROOT)
    s = json.loads(small.stdout)
    assert s["state_bytes"] == 848 and s["stack_doubles"] > 0
    assert d["instructions"] < 7000 < s["instructions"]  # structured (default) / dense
    bad = subprocess.run([sys.executable, "-m", "ddpp_opt.cli", "codegen", str(SPEC), "--out",
                          str(tmp_path), "--run", "exponential forgetting TLS, noisy",
                          "--json"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode == 2 and "forgetting-tls" in json.loads(bad.stdout)["error"]
