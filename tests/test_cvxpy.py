"""CVXPY backend: LS agreement with numpy, solvers, statuses, compiled-once re-solves, bounds."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from problems import random_closed_loop, spread_poles

import ddpp_opt
from ddpp_opt import Status
from ddpp_opt.backends import cvxpy_
from ddpp_opt.errors import (
    IllPosedError,
    InaccurateSolutionWarning,
    InvalidParameterError,
    SolverError,
)
from ddpp_opt.regression import LS, Ridge

cp = pytest.importorskip("cvxpy")


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def poles_for(n, seed=0):
    return spread_poles(np.random.default_rng(100 + seed), n)


def test_import_ddpp_opt_does_not_import_cvxpy():
    code = ("import sys, ddpp_opt; from ddpp_opt.regression import LS, Ridge, StableT; "
            "LS(solver='scs'); Ridge(lam=1.0, f_max=2.0); StableT(eps=0.1); "
            "assert 'cvxpy' not in sys.modules, 'cvxpy imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


# ------------------------------------------------------------------ LS: numpy vs cvxpy

@pytest.mark.parametrize("n,m", [(2, 1), (4, 1), (6, 1), (4, 2), (6, 3), (3, 2), (5, 2), (5, 3)])
@pytest.mark.parametrize("noise", [0.0, 1e-2])
def test_ls_cvxpy_equals_numpy(n, m, noise):
    """Same eta to 1e-8 for d = 0 and d > 0 ((3, 2), (5, 2), (5, 3): unequal indices)."""
    _, _, _, traj = random_closed_loop(n, m, seed=n + m, noise=noise)
    a = place(traj, poles_for(n))
    b = place(traj, poles_for(n), backend="cvxpy")
    assert b.status is Status.OPTIMAL and b.backend == "cvxpy"
    assert b.family_dim == (1 if (n, m) in [(3, 2), (5, 2)] else 2 if (n, m) == (5, 3) else 0)
    assert rel(b.eta, a.eta) <= 1e-8
    assert rel(b.A, a.A) <= 1e-8 and rel(b.F, a.F) <= 1e-8


@pytest.mark.parametrize("solver,tol", [("SCS", 1e-6), ("OSQP", 1e-6)])
def test_other_solvers_agree(solver, tol):
    if solver not in cvxpy_.installed_solvers():
        pytest.skip(f"{solver} not installed")
    _, _, _, traj = random_closed_loop(4, 1, seed=1, noise=1e-3)
    a = place(traj, poles_for(4))
    b = place(traj, poles_for(4), solver=solver.lower())
    assert b.info["solver"] == solver and b.backend == "cvxpy"
    assert rel(b.eta, a.eta) <= tol


# ------------------------------------------------------------------ solvers and statuses

def test_unknown_or_uninstalled_solver_lists_installed():
    installed = ", ".join(cvxpy_.installed_solvers())
    with pytest.raises(InvalidParameterError,
                       match=f"solver: unknown or uninstalled solver 'gurobi'; known: CLARABEL, "
                             f"SCS, ECOS, OSQP; installed: {installed}"):
        LS(solver="gurobi")
    if "ECOS" not in cvxpy_.installed_solvers():
        with pytest.raises(InvalidParameterError, match=f"'ECOS'; installed: {installed}$"):
            place(random_closed_loop(2, 1, 0)[3], [0.1, 0.2], solver="ECOS")


def test_solver_must_handle_the_problem_class():
    traj = random_closed_loop(3, 1, seed=0)[3]
    with pytest.raises(InvalidParameterError,
                       match="solver: OSQP cannot solve this problem \\(a SDP\\); use one of "
                             "CLARABEL, SCS"):
        place(traj, [0.1, 0.2, 0.3], method="stable_t", solver="OSQP")
    with pytest.raises(InvalidParameterError, match="OSQP cannot solve this problem \\(a SOCP\\)"):
        place(traj, [0.1, 0.2, 0.3], f_norm_max=100.0, solver="OSQP")


def test_cvxpy_options_select_or_require_the_cvxpy_backend():
    traj = random_closed_loop(3, 1, seed=0)[3]
    assert place(traj, [0.1, 0.2, 0.3], f_max=1e3).backend == "cvxpy"
    assert place(traj, [0.1, 0.2, 0.3], solver="SCS").backend == "cvxpy"
    assert place(traj, [0.1, 0.2, 0.3]).backend == "numpy"
    with pytest.raises(InvalidParameterError,
                       match="backend: f_max, solver need\\(s\\) backend='cvxpy', got 'numpy'"):
        place(traj, [0.1, 0.2, 0.3], f_max=1.0, solver="SCS", backend="numpy")


@pytest.mark.parametrize("kwargs,match", [
    ({"f_max": -1.0}, "f_max: expected a number > 0.0, got -1.0"),
    ({"f_norm_max": 0}, "f_norm_max: expected a number > 0.0, got 0.0"),
    ({"f_max": float("inf")}, "f_max: expected a finite number"),
    ({"f_norm": "nuclear"}, "f_norm: unknown value 'nuclear'; valid: fro, spectral"),
    ({"solver": 3}, "solver: unknown or uninstalled solver 3"),
    # (resolve() also lists the ClassVars name/backends as valid: reported, not my file)
    ({"tol": 1e-9}, r"unknown option\(s\) \['tol'\] for method 'ls'; valid: .*f_max, f_norm, "
                    r"f_norm_max, .*solver"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(InvalidParameterError, match=match):
        place(random_closed_loop(2, 1, 0)[3], [0.1, 0.2], **kwargs)


def test_status_map_covers_every_cvxpy_status():
    s = cp.settings
    statuses = [s.OPTIMAL, s.OPTIMAL_INACCURATE, s.INFEASIBLE, s.INFEASIBLE_INACCURATE,
                s.UNBOUNDED, s.UNBOUNDED_INACCURATE, s.USER_LIMIT, s.SOLVER_ERROR,
                s.INFEASIBLE_OR_UNBOUNDED]
    assert set(statuses) == set(cvxpy_.STATUS_MAP)
    assert cvxpy_.STATUS_MAP[s.OPTIMAL_INACCURATE] is Status.INACCURATE
    assert cvxpy_.STATUS_MAP[s.USER_LIMIT] is Status.MAX_ITER
    assert cvxpy_.STATUS_MAP[s.INFEASIBLE_INACCURATE] is Status.INFEASIBLE


def test_inaccurate_solution_warns_and_keeps_the_gain(monkeypatch):
    if "SCS" not in cvxpy_.installed_solvers():
        pytest.skip("SCS not installed")
    monkeypatch.setitem(cvxpy_.SOLVER_OPTIONS, "SCS", {"max_iters": 5})
    traj = random_closed_loop(4, 1, seed=1, noise=1e-2)[3]
    with pytest.warns(InaccurateSolutionWarning, match="SCS reports an inaccurate solution"):
        p = place(traj, poles_for(4), solver="SCS")
    assert p.status is Status.INACCURATE and p.ok and np.isfinite(p.F).all()


def test_solver_crash_raises_solver_error(monkeypatch):
    def crash(self, *args, **kwargs):
        raise cp.error.SolverError("Solver 'CLARABEL' failed.")

    cvxpy_.clear_cache()  # the first solve of a structure goes through Problem.solve
    monkeypatch.setattr(cp.Problem, "solve", crash)
    with pytest.raises(SolverError, match="solver: CLARABEL failed on this QP"):
        place(random_closed_loop(2, 1, 0)[3], [0.1, 0.2], backend="cvxpy")


def test_solver_crash_on_the_direct_path_raises_solver_error(monkeypatch):
    import clarabel

    traj = random_closed_loop(2, 1, 0)[3]
    cvxpy_.clear_cache()
    place(traj, [0.1, 0.2], backend="cvxpy")  # compiles; the re-solves go direct

    def crash(*args, **kwargs):
        raise ValueError("bad data")

    monkeypatch.setattr(clarabel, "DefaultSolver", crash)
    with pytest.raises(SolverError, match="solver: CLARABEL failed on this QP .bad data"):
        place(traj, [0.1, 0.2], backend="cvxpy", start=1)


# ------------------------------------------------------------------ compiled once, re-solved

def test_second_window_reuses_the_compiled_problem():
    """Same n, m: the second place() only assigns Parameter values (any window length)."""
    A, B, _, traj = random_closed_loop(4, 1, seed=7, K=300, noise=1e-3)
    poles = poles_for(4)
    cvxpy_.clear_cache()
    first = place(traj, poles, backend="cvxpy", start=0, length=200)
    builds = cvxpy_.cache_info()["builds"]
    second = place(traj, poles, backend="cvxpy", start=60, length=200)
    third = place(traj, poles, backend="cvxpy", start=10, length=250)
    assert first.info["compiled"] and not second.info["compiled"] and not third.info["compiled"]
    assert cvxpy_.cache_info() == {"size": 1, "builds": builds}
    for p in (second, third):  # and the re-solve is of the new window
        ref = place(traj, poles, start=p.window[0], length=p.window[1])
        assert rel(p.eta, ref.eta) <= 1e-8
    assert rel(second.eta, first.eta) > 1e-6
    place(random_closed_loop(3, 1, seed=0)[3], [0.1, 0.2, 0.3], backend="cvxpy")
    assert cvxpy_.cache_info()["builds"] == builds + 1  # another size compiles once more


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("extra", [{}, {"f_box": True}, {"f_norm": "fro"},
                                   {"f_norm": "spectral", "f_box": True}, {"lmi": True},
                                   {"lmi": True, "t_max": True}])
def test_every_structure_is_dpp(m, extra):
    s = cvxpy_.Structure(rows=2 * 12, cols=12, n=3, m=m, **extra)
    entry = cvxpy_._build(s)
    assert entry.problem.is_dpp() and entry.problem.is_dcp()
    assert {"A", "b"} <= set(entry.params)
    assert s.kind == ("sdp" if extra.get("lmi") or (m > 1 and extra.get("f_norm") == "spectral")
                      else "socp" if extra.get("f_norm") else "qp")


def _values(s, rng, **over):
    v = {"A": rng.standard_normal((s.rows, s.cols)), "b": rng.standard_normal(s.rows)}
    if s.f_box or s.f_norm:
        v["EF"] = rng.standard_normal((s.m * s.n, s.cols))
    if s.f_box:
        v["f_max"] = 0.3
    if s.f_norm:
        v["f_norm_max"] = 0.5
    if s.lmi:
        v["G"] = rng.standard_normal((s.n * s.n, s.cols))
        v["g"] = np.eye(s.n).ravel()
        v["eps"] = 0.1
    if s.t_max:
        v["t_max"] = 3.0
    return {**v, **over}


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("extra", [{}, {"f_box": True}, {"f_norm": "fro"},
                                   {"f_norm": "spectral", "f_box": True}, {"lmi": True},
                                   {"lmi": True, "t_max": True}])
def test_direct_resolve_matches_problem_solve(m, extra, monkeypatch):
    """The re-solve fast path (Clarabel on CVXPY's cached compiled data) gives what
    ``Problem.solve`` gives for the same Parameter values: solution and status."""
    s = cvxpy_.Structure(rows=2 * 12, cols=12, n=3, m=m, **extra)
    rng = np.random.default_rng(5)
    first, second = _values(s, rng), _values(s, rng)
    cvxpy_.clear_cache()
    a = cvxpy_.solve_lsq(s, first)
    b = cvxpy_.solve_lsq(s, second)
    assert not a.info["direct"] and b.info["direct"]  # verified after the first solve
    entry = cvxpy_._CACHE[(s, "CLARABEL")]
    for name, value in second.items():  # the same solver data as CVXPY builds itself
        entry.params[name].value = value
    entry.direct.data = entry.problem.get_problem_data("CLARABEL")[0]
    assert entry.direct.matches(second)
    infeasible = _values(s, rng, **({"G": np.zeros((9, 12)), "g": -np.eye(3).ravel()}
                                    if s.lmi else {}))
    c = cvxpy_.solve_lsq(s, infeasible)
    monkeypatch.setattr(cvxpy_, "_try_direct", lambda entry, values: None)
    for res, values in ((b, second), (c, infeasible)):
        cvxpy_.clear_cache()  # a freshly compiled problem solved by Problem.solve
        ref = cvxpy_.solve_lsq(s, values)
        assert not ref.info["direct"] and ref.status is res.status
        if ref.y is not None:  # same data, same solver settings: the same iterates
            assert rel(res.y, ref.y) <= 1e-12
    assert (c.status is Status.INFEASIBLE) == s.lmi


def test_timings_split_setup_and_solver():
    traj = random_closed_loop(4, 1, seed=2)[3]
    p = place(traj, poles_for(4), backend="cvxpy")
    t = p.timings
    assert t.setup > 0 and t.solve > 0 and t.total >= t.setup + t.solve - 1e-9
    assert 0 < p.info["solver_time"] <= t.solve and p.info["solver"] == "CLARABEL"


# ------------------------------------------------------------------ gain bounds

def test_inactive_gain_bounds_change_nothing():
    _, _, _, traj = random_closed_loop(4, 2, seed=3, noise=1e-3)
    ls = place(traj, poles_for(4))
    fmax, fnorm = np.abs(ls.F).max(), np.linalg.norm(ls.F, 2)
    p = place(traj, poles_for(4), f_max=1.5 * fmax, f_norm_max=1.5 * fnorm)
    assert p.status is Status.OPTIMAL and rel(p.F, ls.F) <= 1e-7 and rel(p.A, ls.A) <= 1e-7


def test_bound_on_noiseless_data_that_excludes_the_placing_gain_is_infeasible():
    """m = 1: the placing gain is unique; |F_ij| <= half its largest entry cannot place."""
    A, B, _, traj = random_closed_loop(4, 1, seed=2)
    ls = place(traj, poles_for(4))
    bound = 0.5 * np.abs(ls.F).max()
    p = place(traj, poles_for(4), f_max=bound)
    assert p.status is Status.INFEASIBLE and not p.ok
    assert np.isnan(p.F).all() and np.isnan(p.A).all()
    assert "the gain bounds contradict the data: no gain with |F_ij| <= " in p.message
    eta_b = p.info["eta_bounded"]  # what the bounded regression found: within the bound
    assert np.abs(eta_b[16:]).max() <= bound * (1 + 1e-7)
    with pytest.raises(IllPosedError, match="status 'infeasible'.*gain bounds contradict"):
        place(traj, poles_for(4), f_max=bound, raise_on_failure=True)


def test_active_bound_within_the_noise_is_kept_and_holds():
    _, _, _, traj = random_closed_loop(4, 1, seed=2, noise=1e-2)
    ls = place(traj, poles_for(4))
    bound = 0.99 * np.abs(ls.F).max()
    p = place(traj, poles_for(4), f_max=bound)
    assert p.status is Status.OPTIMAL and "gain bounds active" in p.message
    assert np.abs(p.F).max() <= bound * (1 + 1e-7)
    assert rel(p.F, ls.F) > 1e-4  # the bound moved the gain
    assert p.residual >= ls.residual * (1 - 1e-9)  # LS is the unconstrained minimiser
    assert p.residual <= p.info["residual_allowed"]


@pytest.mark.parametrize("norm", ["spectral", "fro"])
def test_norm_bound(norm):
    """m = 2: spectral is an LMI, Frobenius a cone; both hold at the solution."""
    _, _, _, traj = random_closed_loop(4, 2, seed=2, noise=1e-3)
    ls = place(traj, poles_for(4))
    size = np.linalg.norm(ls.F, 2 if norm == "spectral" else "fro")
    p = place(traj, poles_for(4), f_norm_max=0.99 * size, f_norm=norm)
    assert p.status is Status.OPTIMAL
    assert np.linalg.norm(p.F, 2 if norm == "spectral" else "fro") <= 0.99 * size * (1 + 1e-7)
    q = place(traj, poles_for(4), f_norm_max=0.5 * size, f_norm=norm)
    assert q.status is Status.INFEASIBLE and "||F||_" in q.message


def test_ridge_accepts_gain_bounds():
    _, _, _, traj = random_closed_loop(4, 1, seed=2, noise=1e-2)
    r = place(traj, poles_for(4), method="ridge", lam=1e-2)
    bound = 0.99 * np.abs(r.F).max()
    p = place(traj, poles_for(4), method="ridge", lam=1e-2, f_max=bound)
    assert p.status is Status.OPTIMAL and np.abs(p.F).max() <= bound * (1 + 1e-7)
    assert place(traj, poles_for(4), method="ridge", lam=1e-2,
                 f_max=0.3 * bound).status is Status.INFEASIBLE


def test_gain_bounds_rejected_for_a_solution_family():
    traj = random_closed_loop(3, 2, seed=2)[3]
    with pytest.raises(InvalidParameterError,
                       match="f_max/f_norm_max: gain bounds need a unique solution.*F = W\\^-1 "
                             "F~.*dimension 1"):
        place(traj, [0.2, 0.5, 0.7], f_max=10.0)


def test_formulations_are_hashable_configurations():
    a = Ridge(lam=0.1, f_max=3, solver="clarabel")
    assert a == Ridge(lam=0.1, f_max=3.0, solver="CLARABEL") and hash(a) == hash(Ridge(
        lam=0.1, f_max=3.0, solver="CLARABEL"))
    assert a != Ridge(lam=0.1, f_max=4.0)
    assert ddpp_opt.REGISTRY["ridge"] is Ridge and ddpp_opt.REGISTRY["ls"] is LS

