"""CasADi backend: lazy import, quiet IPOPT, status map, solver cache; TLS on casadi = SVD TLS."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from problems import LAMBDA1, NOISE_3_1, random_closed_loop, spread_poles, table_3_1

import ddpp_opt
from ddpp_opt import IdentityProblem, Status, Target, place
from ddpp_opt.backends import casadi_ as cb
from ddpp_opt.errors import InaccurateSolutionWarning, InvalidParameterError
from ddpp_opt.identity import recover
from ddpp_opt.regression import TLS

NOISE = NOISE_3_1  # Table 3.1, read as standard deviations


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_import_ddpp_opt_does_not_import_casadi():
    code = ("import sys, ddpp_opt, ddpp_opt.backends.casadi_, ddpp_opt.regression.eiv; "
            "print('casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize("native,status", [
    ("Solve_Succeeded", Status.OPTIMAL),
    ("Solved_To_Acceptable_Level", Status.INACCURATE),
    ("Infeasible_Problem_Detected", Status.INFEASIBLE),
    ("Maximum_Iterations_Exceeded", Status.MAX_ITER),
    ("Maximum_CpuTime_Exceeded", Status.MAX_ITER),
    ("Maximum_WallTime_Exceeded", Status.MAX_ITER),
    ("Restoration_Failed", Status.SOLVER_ERROR),
    ("Not_Enough_Degrees_Of_Freedom", Status.SOLVER_ERROR),
    ("Invalid_Number_Detected", Status.SOLVER_ERROR),
])
def test_status_map(native, status):
    assert cb.map_status(native) is status


class FakeSolver:
    """Stands in for an nlpsol Function that ends with a given IPOPT status."""

    def __init__(self, native):
        self.native = native

    def __call__(self, **kw):
        return {"x": kw["x0"], "lam_g": np.zeros(1), "f": 0.0}

    def stats(self):
        return {"return_status": self.native, "iter_count": 3}


def test_acceptable_level_is_inaccurate_with_a_warning():
    with pytest.warns(InaccurateSolutionWarning, match="acceptable"):
        res = cb.solve_nlp(FakeSolver("Solved_To_Acceptable_Level"), np.ones(2), np.ones(1))
    assert res.status is Status.INACCURATE and res.info["iterations"] == 3


def test_non_finite_data_are_a_status_without_calling_ipopt():
    res = cb.solve_nlp(FakeSolver("Solve_Succeeded"), np.ones(2), np.array([1.0, np.nan]))
    assert res.status is Status.SOLVER_ERROR and "not finite" in res.message


def test_real_ipopt_infeasible_and_iteration_limit_statuses():
    ca = cb.casadi()
    x = ca.SX.sym("x", 2)
    nlp = {"x": x, "f": ca.sumsqr(x), "g": ca.sumsqr(x)}
    S = ca.nlpsol("t", "ipopt", nlp, cb.ipopt_options(max_iter=50))
    assert cb.solve_nlp(S, np.ones(2), np.zeros(0), -10.0, -1.0).status is Status.INFEASIBLE
    nlp = {"x": x, "f": (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2}  # Rosenbrock
    S = ca.nlpsol("r", "ipopt", nlp, cb.ipopt_options(max_iter=2))
    res = cb.solve_nlp(S, np.array([-1.2, 1.0]), np.zeros(0), [], [])
    assert res.status is Status.MAX_ITER and res.info["iterations"] == 2


def test_ipopt_prints_nothing(capfd):
    traj = table_3_1(0)
    place(traj, LAMBDA1, method="tls", backend="casadi", start=50, length=400)
    p = place(traj, LAMBDA1, method="eiv", backend="casadi", start=50, length=400,
              noise_std=NOISE, max_iter=1)
    assert p.status is Status.MAX_ITER and np.isnan(p.A).all()
    out, err = capfd.readouterr()
    assert out == "" and err == ""


def test_solver_is_built_once_per_size_and_reused():
    """A second place() with the same sizes fetches the cached IPOPT solver."""
    cb.clear_cache()
    kw = dict(method="eiv", backend="casadi", start=50, length=400, noise_std=NOISE)
    before = cb.cache_info()["builds"]
    p1 = place(table_3_1(1), LAMBDA1, **kw)
    p2 = place(table_3_1(2), LAMBDA1, **kw)
    assert cb.cache_info()["builds"] == before + 1
    assert not p1.info["cached"] and p2.info["cached"]
    assert p2.timings.setup < 0.2 * p1.timings.setup
    place(table_3_1(2), LAMBDA1, **{**kw, "length": 300})  # another size: another solver
    assert cb.cache_info()["builds"] == before + 2
    place(table_3_1(3), LAMBDA1, method="tls", backend="casadi")  # TLS solvers are cached too
    place(table_3_1(4), LAMBDA1, method="tls", backend="casadi")
    assert cb.cache_info()["builds"] == before + 3


def test_get_solver_cache_bookkeeping():
    calls = []
    key = ("test-key", 1)
    s1, _, built1 = cb.get_solver(key, lambda: calls.append(1) or "solver")
    s2, _, built2 = cb.get_solver(key, lambda: calls.append(1) or "other")
    assert (s1, s2, built1, built2, len(calls)) == ("solver", "solver", True, False, 1)


# ----------------------------------------------------------------- TLS: SVD (numpy) == IPOPT
def tls_pair(problem):
    a = TLS().solve(problem, "numpy")
    b = TLS().solve(problem, "casadi")
    assert a.status is Status.OPTIMAL and b.status is Status.OPTIMAL, b.message
    return a.eta, b.eta


@pytest.mark.parametrize("prefilter", [None, 6])
@pytest.mark.parametrize("seed", [0, 1])
def test_tls_casadi_equals_svd_table_3_1(seed, prefilter):
    problem = IdentityProblem.from_window(*table_3_1(seed).window(50, 400),
                                          Target.from_poles(LAMBDA1), prefilter)
    a, b = tls_pair(problem)
    assert rel(b, a) <= 1e-6


@pytest.mark.parametrize("n,m,d", [(4, 2, 0), (3, 2, 1), (6, 2, 0)])
@pytest.mark.parametrize("seed", [0, 1])
def test_tls_casadi_equals_svd_multi_input(n, m, d, seed):
    """Noisy multi-input data; with d > 0 both pick the best-conditioned member of the span of
    the d + 1 smallest right singular vectors."""
    _, _, _, traj = random_closed_loop(n, m, seed, K=200, noise=1e-2)
    problem = IdentityProblem.from_window(*traj.window(),
                                          Target.from_poles(spread_poles(
                                              np.random.default_rng(seed), n), m))
    assert problem.family_dim == d
    a, b = tls_pair(problem)
    assert rel(b, a) <= 1e-6
    _, _, Aa, Ba, _ = recover(a, problem.target)
    _, _, Ab, Bb, _ = recover(b, problem.target)
    assert rel(Ab, Aa) <= 1e-6 and rel(Bb, Ba) <= 1e-6


@pytest.mark.parametrize("n,m", [(3, 2), (5, 2), (4, 3)])
def test_tls_casadi_family_subspace_equals_svd(n, m, monkeypatch):
    """d > 0: the TLS family (its min-norm member) agrees to rounding; the member picked
    afterwards only to the tolerance of best_member's BFGS (~1e-6)."""
    import ddpp_opt.backends.numpy_ as numpy_module  # where the TLS member is chosen

    monkeypatch.setattr(numpy_module, "best_member", lambda eta0, basis, n: eta0)
    for seed in range(3):
        _, _, _, traj = random_closed_loop(n, m, seed, K=200, noise=1e-2)
        problem = IdentityProblem.from_window(*traj.window(), Target.from_poles(
            spread_poles(np.random.default_rng(seed), n), m))
        assert problem.family_dim > 0
        a, b = tls_pair(problem)
        assert rel(b, a) <= 1e-9


@pytest.mark.parametrize("n,m", [(4, 1), (3, 2), (4, 3)])
def test_tls_casadi_noiseless_exact(n, m):
    """Exactly consistent data (R singular) need no special case."""
    A, B, _, traj = random_closed_loop(n, m, 3)
    poles = spread_poles(np.random.default_rng(3), n)
    p = place(traj, poles, method="tls", backend="casadi")
    assert p.status is Status.OPTIMAL and p.backend == "casadi"
    assert rel(p.A, A) <= 1e-8 and rel(p.B, B) <= 1e-8
    assert ddpp_opt.metrics.pole_error(A, B, p.F, poles, pairing="optimal") <= 1e-8


def test_backend_errors_name_the_valid_ones():
    traj = table_3_1(0)
    with pytest.raises(InvalidParameterError, match="'eiv' does not support backend 'numpy'"):
        place(traj, LAMBDA1, method="eiv", backend="numpy")
    with pytest.raises(InvalidParameterError, match="'tls' does not support backend 'nope'"):
        place(traj, LAMBDA1, method="tls", backend="nope")


@pytest.mark.parametrize("backend", ["numpy", "casadi"])
def test_tls_without_solution_is_degenerate(backend):
    """x(k+1) = 0: X has a null space the right-hand side is orthogonal to, V22 = 0 (3.7)."""
    rng = np.random.default_rng(0)
    problem = IdentityProblem(np.zeros((2, 30)), rng.standard_normal((2, 30)),
                              rng.standard_normal((1, 30)), Target.from_poles([0.3, 0.5]))
    sol = TLS().solve(problem, backend)
    assert sol.status is Status.DEGENERATE and sol.eta is None
    assert "TLS solution does not exist" in sol.message
