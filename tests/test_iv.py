"""iv: exact on noiseless data, consistent under measurement noise, the reconstructed v."""

from __future__ import annotations

import numpy as np
import pytest
from problems import A1, B1, F1, LAMBDA1, random_closed_loop, spread_poles
from problems import place_paper as place  # the dissertation's setting: tests/problems.py
from test_casadi import NOISE, rel, table_3_1

from ddpp_opt import IdentityProblem, Status, Target, Trajectory, signals
from ddpp_opt.errors import InvalidParameterError
from ddpp_opt.regression.iv import excitation
from ddpp_opt.simulate import LinearPlant, simulate


@pytest.mark.parametrize("instruments", ["v+x", "v"])
@pytest.mark.parametrize("prefilter", [None, 6])
@pytest.mark.parametrize("n,m", [(4, 1), (3, 2), (4, 2), (5, 3)])
def test_noiseless_exact(n, m, prefilter, instruments):
    A, B, _, traj = random_closed_loop(n, m, 2, K=150)
    poles = spread_poles(np.random.default_rng(2), n)
    p = place(traj, poles, method="iv", instruments=instruments, prefilter=prefilter)
    assert p.status is Status.OPTIMAL, p.message
    assert rel(p.A, A) <= 1e-8 and rel(p.B, B) <= 1e-8


def test_noiseless_exact_without_recorded_v():
    """v reconstructed from u = F0 x0 + v (1.2)."""
    traj = table_3_1(0, noise=None)
    p = place(Trajectory(traj.x, traj.u), LAMBDA1, method="iv", start=50, length=400)
    assert rel(p.A, A1) <= 1e-8 and rel(p.B, B1) <= 1e-8


def test_reconstructed_excitation_converges_to_the_recorded_one():
    """v = u - F0 x0 with F0 fitted over the window: error O(N^-1/2) (v is the LS residual)."""
    err = []
    for N in (400, 3200):
        v = signals.uniform(1, N + 60, -0.5, 0.5, rng=3)
        traj = simulate(LinearPlant(A1, B1, 0.1), F1, v, np.zeros(4), noise_std=NOISE, rng=5)
        problem = IdentityProblem.from_window(*traj.window(50, N), Target.from_poles(LAMBDA1))
        assert problem.V0 is None
        err.append(rel(excitation(problem), traj.v[:, 50:50 + N]))
    assert err[0] < 0.15 and err[1] < 0.5 * err[0]
    with_v = place(traj, LAMBDA1, method="iv", start=50, length=3200)
    without = place(Trajectory(traj.x, traj.u), LAMBDA1, method="iv", start=50, length=3200)
    assert rel(without.A, with_v.A) < 0.1 * np.linalg.norm(with_v.A - A1) / np.linalg.norm(A1)


def model_error(method, N, seed, **kw):
    v = signals.uniform(1, N + 60, -0.5, 0.5, rng=seed)
    traj = simulate(LinearPlant(A1, B1, 0.1), F1, v, np.zeros(4), noise_std=NOISE,
                    rng=seed + 10_000)
    p = place(traj, LAMBDA1, method=method, start=50, length=N, **kw)
    return np.linalg.norm(p.A - A1, 2)


def test_consistent_under_measurement_noise():
    """Table 3.1 noise: the IV error shrinks with N (like N^-1/2), TLS + PF's bias does not."""
    seeds = range(5)
    iv = [np.median([model_error("iv", N, s) for s in seeds]) for N in (400, 3200)]
    tls = [np.median([model_error("tls", N, s, prefilter=6) for s in seeds]) for N in (400, 3200)]
    assert iv[1] < 0.5 * iv[0] and iv[0] < 0.1 * tls[0]
    assert tls[1] > 0.7 * tls[0]


def test_too_few_samples_for_the_lags_is_a_status():
    _, _, _, traj = random_closed_loop(2, 1, 0, K=12)
    p = place(traj, [0.1, 0.2], method="iv", instruments="v", lags=12)
    assert p.status is Status.DEGENERATE and "lags" in p.message


@pytest.mark.parametrize("kwargs,match", [
    (dict(instruments="z"), "instruments: unknown value 'z'; valid: v, v\\+x"),
    (dict(lags=0), "lags: expected an integer in \\[1, inf\\], got 0"),
    (dict(lags=1.5), "lags: expected an integer"),
])
def test_bad_options(kwargs, match):
    with pytest.raises(InvalidParameterError, match=match):
        place(table_3_1(0), LAMBDA1, method="iv", **kwargs)
