"""eiv: exact recovery, the Table 3.1 improvement over TLS + PF, statuses, option checks."""

from __future__ import annotations

import numpy as np
import pytest
from problems import A1, B1, LAMBDA1, random_closed_loop, spread_poles
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from test_casadi import NOISE, rel, table_3_1

from ddpp_opt import Status, Target, metrics
from ddpp_opt.backends.numpy_ import model_identity
from ddpp_opt.errors import DimensionError, IllPosedError, InvalidParameterError
from ddpp_opt.identity import recover
from ddpp_opt.regression import EIV

WINDOW = dict(start=50, length=400)


def medians(results):
    return {k: float(np.median([r[k] for r in results])) for k in metrics.METRICS}


def table_3_1_runs(seeds):
    """Metrics (Table 3.1) of eiv and TLS + PF on the same noisy trajectories."""
    eiv, tls_pf = [], []
    for seed in seeds:
        traj = table_3_1(seed)
        for out, kw in ((eiv, dict(method="eiv", noise_std=NOISE)),
                        (tls_pf, dict(method="tls", prefilter=6))):
            p = place(traj, LAMBDA1, **WINDOW, **kw)
            assert p.status is Status.OPTIMAL, p.message
            out.append(metrics.evaluate(p.F, p.A, p.B, A1, B1, LAMBDA1, h=0.1))
    return medians(eiv), medians(tls_pf)


def check_acceptance(e, t):
    assert e["dA"] <= t["dA"] / 30 and e["dB"] <= t["dB"] / 30 and e["dG"] <= t["dG"] / 30
    assert e["dlambda_A"] <= t["dlambda_A"] / 10
    assert e["dlambda_Ad"] <= t["dlambda_Ad"]


def test_table_3_1_eiv_beats_tls_prefilter_8_seeds():
    e, t = table_3_1_runs(range(8))
    check_acceptance(e, t)
    assert e["dA"] < 0.02 and e["dG"] < 1.0  # TLS + PF: ~2 and ~30


@pytest.mark.slow
def test_table_3_1_eiv_beats_tls_prefilter_50_seeds():
    e, t = table_3_1_runs(range(50))
    check_acceptance(e, t)


def test_noiseless_table_3_1_with_exact_channels_is_exact():
    p = place(table_3_1(0, noise=None), LAMBDA1, method="eiv", noise_std=NOISE, **WINDOW)
    assert p.status is Status.OPTIMAL
    assert rel(p.A, A1) <= 1e-8 and rel(p.B, B1) <= 1e-8
    assert metrics.pole_error(A1, B1, p.F, LAMBDA1) <= 1e-8


@pytest.mark.parametrize("backend", ["structured", "casadi"])
@pytest.mark.parametrize("n,m", [(2, 1), (4, 1), (3, 2), (4, 2)])
def test_noiseless_random_plants_are_exact(n, m, backend):
    A, B, _, traj = random_closed_loop(n, m, 4, K=120)
    poles = spread_poles(np.random.default_rng(4), n)
    p = place(traj, poles, method="eiv", backend=backend)  # equal weights in every channel
    assert p.status is Status.OPTIMAL
    assert rel(p.A, A) <= 1e-7 and rel(p.B, B) <= 1e-7
    assert metrics.pole_error(A, B, p.F, poles, pairing="optimal") <= 1e-7


@pytest.mark.parametrize("n,m", [(4, 1), (3, 2)])
def test_noisy_random_plants_beat_tls(n, m):
    """All channels noisy (no exact rows): eiv is better than TLS + PF on the model."""
    errs = {"eiv": [], "tls": []}
    for seed in range(4):
        A, B, _, traj = random_closed_loop(n, m, seed, K=200, noise=1e-3)
        poles = spread_poles(np.random.default_rng(seed), n)
        for meth, kw in (("eiv", dict(noise_std=[1e-3] * n)), ("tls", dict(prefilter=6))):
            p = place(traj, poles, method=meth, **kw)
            assert p.ok
            errs[meth].append(rel(p.A, A))
    assert np.median(errs["eiv"]) < 0.8 * np.median(errs["tls"])


def test_fit_uses_the_raw_window_and_estimates_the_noise():
    """The prefilter only feeds the initial guess; E is the measurement noise."""
    traj = table_3_1(0)
    p = place(traj, LAMBDA1, method="eiv", noise_std=NOISE, **WINDOW)
    q = place(traj, LAMBDA1, method="eiv", noise_std=NOISE, prefilter=6, **WINDOW)
    assert rel(q.A, p.A) <= 1e-8
    E, E_true = p.info["E"], (traj.x - traj.x_true)[:, 50:451]
    assert np.all(E[1:3] == 0)  # exact channels
    assert rel(E[[0, 3]], E_true[[0, 3]]) < 0.15


def test_init_and_exact_tol_do_not_move_the_optimum():
    traj = table_3_1(1)
    ref = place(traj, LAMBDA1, method="eiv", noise_std=NOISE, **WINDOW)
    tls = place(traj, LAMBDA1, method="eiv", noise_std=NOISE, init="tls", **WINDOW)
    assert rel(tls.A, ref.A) <= 1e-8
    hard = place(traj, LAMBDA1, method="eiv", noise_std=NOISE, exact_tol=3e-3, **WINDOW)
    # the soft exact rows move the estimate by ~0.3 exact_tol^2 of its own error
    assert np.linalg.norm(ref.A - hard.A) <= 1e-2 * np.linalg.norm(hard.A - A1)


@pytest.mark.parametrize("backend,native", [("casadi", "Maximum_Iterations"),
                                            ("structured", "max_iter = 1")])
def test_iteration_limit_is_a_status_not_a_crash(backend, native):
    traj = table_3_1(0)
    p = place(traj, LAMBDA1, method="eiv", backend=backend, noise_std=NOISE, max_iter=1,
              **WINDOW)
    assert p.status is Status.MAX_ITER and native in p.message
    assert np.isnan(p.F).all() and np.isnan(p.A).all()
    with pytest.raises(IllPosedError, match="max_iter"):
        place(traj, LAMBDA1, method="eiv", backend=backend, noise_std=NOISE, max_iter=1,
              raise_on_failure=True, **WINDOW)


@pytest.mark.parametrize("n,m", [(4, 1), (3, 2), (5, 3)])
def test_model_eta_is_the_model_based_identity(n, m):
    A, B, _, _ = random_closed_loop(n, m, 7)
    t = Target.from_poles(spread_poles(np.random.default_rng(7), n), m)
    T, F, Ar, Br, _ = recover(model_identity(A, B, t), t)
    assert rel(Ar, A) <= 1e-9 and rel(Br, B) <= 1e-9
    assert metrics.pole_error(A, B, F, t.poles, pairing="optimal") <= 1e-8


@pytest.mark.parametrize("kwargs,exc,match", [
    (dict(noise_std=[1e-3, -1, 0, 0]), InvalidParameterError, "noise_std: expected standard"),
    (dict(noise_std=[0, 0, 0, 0]), InvalidParameterError, "not all zero"),
    (dict(noise_std="abc"), InvalidParameterError, "noise_std: expected a real numeric"),
    (dict(noise_std=[1e-3, 1e-4]), DimensionError, "noise_std: expected 4 entries"),
    (dict(init="zero"), InvalidParameterError, "init: unknown value 'zero'; valid: ls, tls"),
    (dict(exact_tol=0.0), InvalidParameterError, "exact_tol: expected a number > 0.0"),
    (dict(exact_tol=2.0), InvalidParameterError, "exact_tol: expected a number <= 1.0"),
    (dict(max_iter=0), InvalidParameterError, "max_iter: expected an integer in"),
    (dict(sigma=[1, 1, 1, 1]), InvalidParameterError, r"unknown option\(s\) \['sigma'\]"),
])
def test_bad_options(kwargs, exc, match):
    with pytest.raises(exc, match=match):
        place(table_3_1(0), LAMBDA1, method="eiv", **WINDOW, **kwargs)


def test_instance_api_and_hashable_configuration():
    form = EIV(noise_std=np.array(NOISE))
    assert form.noise_std == tuple(NOISE) and hash(form) == hash(EIV(noise_std=NOISE))
    p = place(table_3_1(0), LAMBDA1, method=form, **WINDOW)
    assert p.ok and p.method == "eiv" and p.backend == "structured"
