"""CVXPY backend: LS agreement with numpy, solvers, statuses, compiled-once re-solves, bounds."""

from __future__ import annotations

import subprocess
import sys
import types
import warnings

import numpy as np
import pytest
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from problems import random_closed_loop, spread_poles

import ddpp_opt
from ddpp_opt import Status
from ddpp_opt.backends import cvxpy_
from ddpp_opt.errors import (
    DimensionError,
    IllPosedError,
    InaccurateSolutionWarning,
    InvalidParameterError,
    NonFiniteError,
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


def test_the_direct_path_does_not_import_cvxpy():
    """Clarabel on the library's own data: CVXPY is needed only for the reference path."""
    code = ("import sys, numpy as np, ddpp_opt; rng = np.random.default_rng(0); "
            "x = rng.standard_normal((2, 31)); u = rng.standard_normal((1, 30)); "
            "p = ddpp_opt.place(ddpp_opt.Trajectory(x, u), [0.1, 0.2], backend='cvxpy'); "
            "assert p.info['direct'], p.message; "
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

    cvxpy_.clear_cache()
    monkeypatch.setattr(cvxpy_, "DEFAULT_PATH", "cvxpy")  # the reference path
    monkeypatch.setattr(cp.Problem, "solve", crash)
    with pytest.raises(SolverError, match="solver: CLARABEL failed on this QP"):
        place(random_closed_loop(2, 1, 0)[3], [0.1, 0.2], backend="cvxpy")


def test_numerical_failure_on_the_direct_path_raises_solver_error(monkeypatch):
    """As ``Problem.solve`` raises for Clarabel's failure statuses, so does the direct path."""
    import clarabel

    class Failed:
        def __init__(self, *args):
            pass

        def solve(self):
            return types.SimpleNamespace(status="NumericalError", x=[], iterations=3,
                                         solve_time=1e-4)

    cvxpy_.clear_cache()
    monkeypatch.setattr(clarabel, "DefaultSolver", Failed)
    with pytest.raises(SolverError, match="solver: CLARABEL failed on this QP .NumericalError"):
        place(random_closed_loop(2, 1, 0)[3], [0.1, 0.2], backend="cvxpy")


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
    assert first.info["direct"] and second.info["direct"]  # Clarabel on the library's data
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


STRUCTURES = [{}, {"f_box": True}, {"f_norm": "fro"}, {"f_norm": "spectral"},
              {"f_norm": "spectral", "f_box": True}, {"lmi": True}, {"lmi": True, "t_max": True},
              {"lmi": True, "t_max": True, "f_box": True, "f_norm": "spectral"}]
"""Every constraint kind and combination the formulations pose (and one with all of them)."""


def test_svec_is_clarabels_psd_triangle():
    """Upper triangle by columns, sqrt(2) off the diagonal: svec(S) . svec(T) = trace(S T)."""
    from ddpp_opt.backends.clarabel_ import svec_index

    rng = np.random.default_rng(0)
    S, T = (a + a.T for a in rng.standard_normal((2, 4, 4)))
    r, c = svec_index(4)
    w = np.where(r == c, 1.0, np.sqrt(2.0))
    assert r.tolist() == [0, 0, 1, 0, 1, 2, 0, 1, 2, 3] and (r <= c).all()
    assert np.isclose((w * S[r, c]) @ (w * T[r, c]), np.trace(S @ T))


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("extra", STRUCTURES)
def test_conic_data_are_the_constraints(m, extra):
    """The slacks ``s = b - A x`` of the library's Clarabel data, at any (y, r), are exactly the
    constraint functions of the Structure (computed here independently), cone by cone."""
    from ddpp_opt.backends.clarabel_ import ConicData, svec_index

    s = cvxpy_.Structure(rows=2 * 12, cols=12, n=3, m=m, **extra)
    rng = np.random.default_rng(3)
    v = _values(s, rng)
    data = ConicData(s)
    P, q, A, b = data.problem_data(v)
    y, r = rng.standard_normal(s.cols), rng.standard_normal(s.rows)
    x = np.concatenate([y, r])
    assert np.isclose(x @ (P @ x) / 2, r @ r) and not q.any()
    assert (P.toarray() == np.triu(P.toarray())).all()  # Clarabel reads the upper triangle
    slack = b - A @ x

    def svec(S):
        i, j = svec_index(S.shape[0])
        return np.where(i == j, 1.0, np.sqrt(2.0)) * S[i, j]

    expected = [v["b"] - (v["A"] @ y - r)]  # zero cone: r = A y - b
    if s.f_box or s.f_norm:
        f = v["EF"] @ y
        F = f.reshape(s.m, s.n)
    if s.f_box:
        expected += [v["f_max"] - f, v["f_max"] + f]
    if s.f_norm and not (s.f_norm == "spectral" and m > 1):
        expected += [[v["f_norm_max"]], f]
    if s.f_norm == "spectral" and m > 1:
        c = v["f_norm_max"]
        expected.append(svec(np.block([[c * np.eye(m), F], [F.T, c * np.eye(s.n)]])))
    if s.lmi:
        M = (v["G"] @ y + v["g"]).reshape(s.n, s.n)
        expected.append(svec(M + M.T - 2 * v["eps"] * np.eye(s.n)))
    if s.t_max:
        t, In = v["t_max"], np.eye(s.n)
        expected.append(svec(np.block([[t * In, M], [M.T, t * In]])))
    assert np.allclose(slack, np.concatenate(expected), rtol=1e-13, atol=1e-13)
    sizes = [getattr(cone, "dim", None) for cone in data.cones]
    assert len(data.cones) == 1 + s.f_box + bool(s.f_norm) + s.lmi + s.t_max, sizes


def _objective(v, y):
    return float(np.sum((v["A"] @ y - v["b"]) ** 2))


@pytest.mark.parametrize("m", [1, 2])
@pytest.mark.parametrize("extra", STRUCTURES)
def test_direct_path_matches_cvxpy(m, extra):
    """Clarabel on the library's data (``path="direct"``) against CVXPY's ``Problem.solve``
    (the reference) for the same Parameter values: the same status and optimal value (1e-7
    relative) and the same minimiser to what the solver tolerance (1e-8 on the gap) fixes: 1e-4
    on these unscaled random problems (on the library's own scaled problems the minimisers agree
    to 5e-7: the next test). That the data are exactly the constraints is the test above."""
    s = cvxpy_.Structure(rows=2 * 12, cols=12, n=3, m=m, **extra)
    rng = np.random.default_rng(5)
    feasible = _values(s, rng)
    infeasible = _values(s, rng, **({"G": np.zeros((9, 12)), "g": -np.eye(3).ravel()}
                                    if s.lmi else {}))
    cvxpy_.clear_cache()
    for values in (feasible, infeasible):
        a = cvxpy_.solve_lsq(s, values)
        b = cvxpy_.solve_lsq(s, values, path="cvxpy")
        assert a.info["direct"] and not b.info["direct"]
        assert a.status is b.status and a.message == b.message.replace(
            f"{b.info['iterations']} it", f"{a.info['iterations']} it")
        assert (a.status is Status.INFEASIBLE) == (s.lmi and values is infeasible)
        if b.y is not None:
            fa, fb = _objective(values, a.y), _objective(values, b.y)
            assert abs(fa - fb) <= 1e-7 * fb + 1e-9
            assert rel(a.y, b.y) <= 1e-4


BOUNDED = [{"f_max": 0.9}, {"f_norm_max": 0.9, "f_norm": "spectral"},
           {"f_norm_max": 0.9, "f_norm": "fro"}, {"f_max": 0.9, "f_norm_max": 0.95},
           {"method": "ridge", "lam": 1e-2, "f_max": 0.9}]
"""Gain bounds as fractions of the LS gain's size (active), for the test below."""


@pytest.mark.parametrize("n,m", [(4, 1), (3, 1), (6, 3)])
@pytest.mark.parametrize("kwargs", [{}, *BOUNDED, {"method": "stable_t", "eps": 0.3},
                                    {"method": "stable_t", "eps": 0.05, "t_max": 2.0}])
def test_formulations_direct_equal_cvxpy(n, m, kwargs, monkeypatch):
    """Every formulation's CVXPY-backend problem on both paths: same status, eta to 5e-7."""
    _, _, _, traj = random_closed_loop(n, m, seed={4: 2, 3: 0, 6: 1}[n], noise=1e-2)
    poles = poles_for(n)
    ls = place(traj, poles)
    size = {"f_max": np.abs(ls.F).max(), "spectral": np.linalg.norm(ls.F, 2),
            "fro": np.linalg.norm(ls.F)}
    kwargs = dict(kwargs)
    for key in ("f_max", "f_norm_max"):
        if key in kwargs:
            kwargs[key] *= size[kwargs.get("f_norm", "spectral") if key == "f_norm_max" else key]
    out = {}
    for path in ("auto", "cvxpy"):
        cvxpy_.clear_cache()  # a fresh CVXPY problem (a cached one re-solves by update())
        monkeypatch.setattr(cvxpy_, "DEFAULT_PATH", path)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", InaccurateSolutionWarning)
            out[path] = place(traj, poles, backend="cvxpy", **kwargs)
    a, b = out["auto"], out["cvxpy"]
    assert a.status is b.status
    assert a.info.get("direct", True) and not b.info.get("direct", False)
    if b.ok:
        assert rel(a.eta, b.eta) <= 5e-7


def test_bad_values_name_the_parameter():
    s = cvxpy_.Structure(rows=4, cols=3, n=1, m=2, f_box=True)
    good = {"A": np.eye(4, 3), "b": np.ones(4), "EF": np.ones((2, 3)), "f_max": 1.0}
    with pytest.raises(InvalidParameterError, match=r"values: expected the Parameters \['A', "
                                                    r"'EF', 'b', 'f_max'\].*got \['A', 'b'\]"):
        cvxpy_.solve_lsq(s, {"A": good["A"], "b": good["b"]})
    with pytest.raises(DimensionError, match=r"values\['EF'\]: expected shape \(2, 3\), got "
                                             r"\(3, 2\)"):
        cvxpy_.solve_lsq(s, dict(good, EF=np.ones((3, 2))))
    with pytest.raises(NonFiniteError, match=r"values\['b'\]: expected finite numbers"):
        cvxpy_.solve_lsq(s, dict(good, b=np.array([1.0, np.nan, 0, 0])))
    with pytest.raises(InvalidParameterError, match=r"values\['f_max'\]: expected a bound >= 0"):
        cvxpy_.solve_lsq(s, dict(good, f_max=-1.0))
    with pytest.raises(InvalidParameterError, match="path: expected one of auto, direct, cvxpy, "
                                                    "got 'fast'"):
        cvxpy_.solve_lsq(s, good, path="fast")
    if "SCS" in cvxpy_.installed_solvers():
        with pytest.raises(InvalidParameterError, match="path: 'direct' needs solver CLARABEL, "
                                                        "got SCS"):
            cvxpy_.solve_lsq(s, good, "SCS", path="direct")
    assert cvxpy_.solve_lsq(s, good).status is Status.OPTIMAL


@pytest.mark.parametrize("kwargs,match", [
    ({"rows": 0}, "rows: expected an integer >= 1, got 0"),
    ({"m": 1.5}, "m: expected an integer >= 1, got 1.5"),
    ({"f_norm": "nuclear"}, "f_norm: expected '', 'fro' or 'spectral', got 'nuclear'"),
    ({"t_max": True}, "t_max: the bound on sigma_max.M. needs lmi=True"),
])
def test_bad_structure_names_the_field(kwargs, match):
    with pytest.raises(InvalidParameterError, match=match):
        cvxpy_.Structure(**{"rows": 4, "cols": 3, "n": 1, "m": 2, **kwargs})


def test_a_bad_clarabel_setting_names_it():
    from ddpp_opt.backends.clarabel_ import ConicData

    s = cvxpy_.Structure(rows=4, cols=3, n=1, m=2)
    with pytest.raises(InvalidParameterError, match="settings: tol_gapp=1e-09 is not a Clarabel "
                                                    "setting"):
        ConicData(s, {"tol_gapp": 1e-9})
    assert ConicData(s, {"max_iter": 50}).clarabel_settings.max_iter == 50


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

