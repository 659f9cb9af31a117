"""ridge: lam -> 0 tends to LS, numpy closed form = CVXPY, priors from the initial model (3.32)."""

from __future__ import annotations

import numpy as np
import pytest
from problems import F1, F2, LAMBDA1, LAMBDA2, A1u, A2u, B1u, B2u, random_closed_loop, spread_poles
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from test_stable_t import SUBSYSTEMS, table_3_1

from ddpp_opt import IdentityProblem, Status, Target, metrics
from ddpp_opt.backends.numpy_ import model_identity
from ddpp_opt.errors import DimensionError, InvalidParameterError
from ddpp_opt.identity import recover
from ddpp_opt.regression import Ridge
from ddpp_opt.regression.ridge import prior_eta


def rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def poles_for(n):
    return spread_poles(np.random.default_rng(100), n)


def test_lam_to_zero_tends_to_ls_on_both_backends():
    """Noisy 4x1 closed loop: ||eta(lam) - eta_ls|| / ||eta_ls|| shrinks like lam (O(lam))."""
    _, _, _, traj = random_closed_loop(4, 1, seed=2, noise=1e-2)
    ls = place(traj, poles_for(4))
    lams = 10.0 ** -np.arange(1, 10)
    errs = []
    for lam in lams:
        r = place(traj, poles_for(4), method="ridge", lam=lam)
        rc = place(traj, poles_for(4), method="ridge", lam=lam, backend="cvxpy")
        assert rel(rc.eta, r.eta) <= 1e-7  # closed form = CVXPY at every lam
        errs.append(rel(r.eta, ls.eta))
    errs = np.array(errs)
    assert np.all(np.diff(errs) < 0)  # monotone convergence
    slope = errs[2:] / lams[2:]  # linear regime: err ~ c lam with a fixed c
    assert slope.max() / slope.min() < 1.5
    assert errs[-1] < 1e-7
    assert place(traj, poles_for(4), method="ridge", lam=0.0).eta.tolist() == ls.eta.tolist()


@pytest.mark.parametrize("n,m,d", [(2, 1, 0), (4, 1, 0), (4, 2, 0), (3, 2, 1), (5, 3, 2)])
def test_numpy_equals_cvxpy(n, m, d):
    _, _, _, traj = random_closed_loop(n, m, seed=n, noise=1e-3)
    kw = dict(method="ridge", lam=1e-2, prior=np.linspace(-1, 1, (n + m) * n + d))
    a, b = place(traj, poles_for(n), **kw), place(traj, poles_for(n), backend="cvxpy", **kw)
    assert a.family_dim == d and a.status is b.status is Status.OPTIMAL
    assert rel(b.eta, a.eta) <= 1e-7


def test_closed_form_solves_the_normal_equations():
    """(X^T X + lam W^2) eta = X^T U + lam W^2 eta_prior, from X, U directly."""
    _, _, _, traj = random_closed_loop(3, 1, seed=5, noise=1e-2)
    problem = IdentityProblem.from_window(*traj.window(), Target.from_poles([0.1, 0.2, 0.3]))
    X, U = problem.XU
    w, prior, lam = np.linspace(0.5, 2.0, 12), np.ones(12), 3.0
    eta = Ridge(lam=lam, prior=prior, weight=w).solve(problem).eta
    lhs = X.T @ X + lam * np.diag(w**2)
    assert rel(eta, np.linalg.solve(lhs, X.T @ U + lam * w**2 * prior)) <= 1e-9


def test_huge_lam_returns_the_prior():
    _, _, _, traj = random_closed_loop(3, 1, seed=5, noise=1e-2)
    prior = np.arange(12.0)
    p = Ridge(lam=1e12, prior=prior).solve(IdentityProblem.from_window(
        *traj.window(), Target.from_poles([0.1, 0.2, 0.3])))
    assert rel(p.eta, prior) <= 1e-6


# ------------------------------------------------------------------ priors from a model

@pytest.mark.parametrize("sub", [1, 2])
def test_initial_gain_3_35_places_the_poles_on_the_initial_model_3_32(sub):
    """The model-based identity on (3.32) returns the (3.35) gain up to its printed digits."""
    _, _, Au, Bu, F, poles, _, _ = SUBSYSTEMS[sub]
    n = Au.shape[0]
    eta = model_identity(Au, Bu, Target.from_poles(poles))
    F_mb = eta[n * n:].reshape(1, n)
    assert rel(F_mb, F) <= 3e-3
    assert metrics.pole_error(Au, Bu, F_mb, poles) <= 1e-8


@pytest.mark.parametrize("A0,B0,F0,poles", [(A1u, B1u, F1, LAMBDA1), (A2u, B2u, F2, LAMBDA2)])
def test_prior_with_the_given_gain_keeps_it(A0, B0, F0, poles):
    n = A0.shape[0]
    target = Target.from_poles(poles)
    eta = model_identity(A0, B0, target, F0)
    T0 = eta[: n * n].reshape(n, n)
    assert np.array_equal(eta[n * n:].reshape(1, n), F0)
    # (3.35) is rounded, so T0 solves T0 B0 = Bd, T0 (A0 + B0 F0) = Ad T0 to ~1e-3 relative
    assert rel(T0 @ B0, target.Bd) <= 3e-3
    assert rel(T0 @ (A0 + B0 @ F0), target.Ad @ T0) <= 1e-3


def test_model_prior_of_the_true_plant_is_exact_also_for_a_family():
    """n = 3, m = 2 (d = 1): the model identity with coupling unknowns recovers (A, B)."""
    A, B, _, traj = random_closed_loop(3, 2, seed=1)
    target = Target.from_poles([0.2, 0.5, 0.7], 2)
    eta = model_identity(A, B, target)
    _, F, Ai, Bi, _ = recover(eta, target)
    assert eta.size == 16 and rel(Ai, A) <= 1e-8 and rel(Bi, B) <= 1e-8
    assert metrics.pole_error(A, B, F, [0.2, 0.5, 0.7], pairing="optimal") <= 1e-8
    ls = place(traj, target)
    assert abs(np.linalg.cond(eta[:9].reshape(3, 3)) - ls.cond_T) <= 1e-3 * ls.cond_T


def test_prior_forms_agree():
    _, _, _, traj = random_closed_loop(4, 1, seed=0, noise=1e-3)
    problem = IdentityProblem.from_window(*traj.window(), Target.from_poles(poles_for(4)))
    A0, B0 = A1u, B1u  # any 4 x 1 model
    as_model = Ridge(prior=(A0, B0))
    as_eta = Ridge(prior=prior_eta(as_model.prior, problem))
    assert rel(as_eta.solve(problem).eta, as_model.solve(problem).eta) <= 1e-12
    assert Ridge(prior=(A0, B0)) == as_model and hash(Ridge(prior=[A0, B0])) == hash(as_model)


def test_prior_from_3_32_improves_the_noisy_table_3_1_model():
    """Table 3.1 (b): LS on noisy data gives dA1 ~ 30; ridge towards (3.32) with (3.35) gives
    a model error below that of TLS (c)."""
    traj = table_3_1(1, seed=0)
    kw = dict(start=50, length=400)
    A1, B1 = SUBSYSTEMS[1][:2]
    ls = place(traj, LAMBDA1, **kw)
    r = place(traj, LAMBDA1, method="ridge", lam=1.0, prior=(A1u, B1u, F1), **kw)
    dA_ls, dA_r = metrics.model_error(ls.A, A1), metrics.model_error(r.A, A1)
    assert dA_ls > 10 and dA_r < 1.0 and dA_r < metrics.model_error(A1u, A1) * 2
    rc = place(traj, LAMBDA1, method="ridge", lam=1.0, prior=(A1u, B1u, F1), backend="cvxpy",
               **kw)
    assert rel(rc.eta, r.eta) <= 1e-7


# ------------------------------------------------------------------ bad input

@pytest.mark.parametrize("kwargs,exc,match", [
    ({"lam": -1.0}, InvalidParameterError, "lam: expected a number >= 0.0, got -1.0"),
    ({"lam": "big"}, InvalidParameterError, "lam: expected a real number, got 'big'"),
    ({"weight": [-1.0] * 12}, InvalidParameterError, "weight: expected nonnegative values"),
    ({"weight": np.ones(5)}, DimensionError, "weight: expected p = 12 entries, got 5"),
    ({"prior": np.ones(4)}, DimensionError, "prior: expected eta_prior with p = 12 entries"),
    ({"prior": (np.eye(3), np.ones((2, 1)))}, DimensionError,
     r"prior\[1\] \(B0\): expected 3 rows"),
    ({"prior": (np.eye(3), np.ones((3, 1)), np.ones((1, 2)))}, DimensionError,
     r"prior\[2\] \(F0\): expected 3 columns"),
    ({"prior": np.full(12, np.nan)}, InvalidParameterError, "prior: expected finite values"),
    ({"alpha": 1.0}, InvalidParameterError, r"unknown option\(s\) \['alpha'\] for method "
                                            r"'ridge'; valid: .*lam, .*prior"),
])
def test_bad_options(kwargs, exc, match):
    traj = random_closed_loop(3, 1, seed=0)[3]
    with pytest.raises(exc, match=match):
        place(traj, [0.1, 0.2, 0.3], method="ridge", **kwargs)
