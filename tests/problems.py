"""Reference problems shared by the tests: random closed loops and the printed Chapter 3 data."""

from __future__ import annotations

import numpy as np
from scipy.signal import place_poles

from ddpp_opt import Trajectory, signals
from ddpp_opt.mechanics.robot import printed
from ddpp_opt.simulate import LinearPlant, simulate

# (3.31) and (3.32) as printed, from their one home ddpp_opt.mechanics.robot.printed, which
# corrects A1[3, 1]: the print's 3.5299 is a typo for 3.5399. Evidence (tests/test_metrics.py):
# with 3.5399, ||A1(3.32) - A1||_2 = 0.5317 = Table 3.1's initial dA1 and max eig(A1) = 1.7838 =
# section 3.3.2's "unstable eigenvalue"; with 3.5299 they are 0.5388 and 1.7831.
_P331, _P332 = printed("3.31"), printed("3.32")
A1, B1, A2, B2 = (_P331[k] for k in ("A1", "B1", "A2", "B2"))
A1_PRINTED_ENTRY = 3.5299
A1u, B1u, A2u, B2u = (_P332[k] for k in ("A1", "B1", "A2", "B2"))  # (3.32): the uncertain model
LAMBDA1 = np.array([6.0355e-5, 0.5253, 0.5745, 0.7630])  # (3.33)
LAMBDA2 = np.array([6.0426e-5, 0.7835])  # (3.34)
F1, F2 = _P331["F1"], _P331["F2"]  # (3.35)


def spread_poles(rng: np.random.Generator, n: int, gap: float = 0.08) -> np.ndarray:
    """n real poles in (-0.9, 0.9), pairwise at least ``gap`` apart (well-conditioned)."""
    while True:
        p = np.sort(rng.uniform(-0.9, 0.9, n))
        if n == 1 or np.min(np.diff(p)) >= min(gap, 1.6 / (2 * n)):
            return p


def random_closed_loop(n: int, m: int, seed: int, K: int | None = None, rho: float | None = None,
                       noise: float = 0.0):
    """A random controllable plant under a random stabilising feedback with uniform excitation.

    Returns ``(A, B, F0, traj)``; ``rho`` sets the plant's spectral radius (default random in
    [0.5, 1.3], so unstable plants are included).
    """
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= (rho or rng.uniform(0.5, 1.3)) / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    F0 = -place_poles(A, B, spread_poles(rng, n) * 0.7).gain_matrix
    K = K or 12 * (n + m)
    x = np.zeros((n, K + 1))
    x[:, 0] = rng.standard_normal(n)
    v = rng.uniform(-1, 1, (m, K))
    u = np.zeros((m, K))
    for k in range(K):
        u[:, k] = F0 @ x[:, k] + v[:, k]
        x[:, k + 1] = A @ x[:, k] + B @ u[:, k]
    xm = x + noise * rng.standard_normal(x.shape)
    return A, B, F0, Trajectory(xm, u, v, x_true=x)


PAPER = {"realization": "canonical", "normalize": False, "offset": False, "verify": False}
"""``place()`` options of the dissertation's setting (the library's behaviour before issue 11):
the canonical target, the data's own units, no offset, no independent verdict. Tests of the
identity's mechanics (backend agreement, family members, the printed tables) use it so that
they test the problem they were written for."""


def place_paper(*args, **kwargs):
    """:func:`ddpp_opt.place` with :data:`PAPER` defaults (explicit keywords win)."""
    import ddpp_opt

    return ddpp_opt.place(*args, **{**PAPER, **kwargs})


def tls_window(rng: np.random.Generator, rows: int, p: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A nearly rank-deficient ``[X U]`` (U = X a + 1e-3 noise, ``rows`` x (p + 1)) for the TLS
    tests: the matrix, its R factor (upper triangle of ``dgeqrf``) and the least-squares
    ``eta``."""
    from scipy.linalg import lapack

    Z = rng.standard_normal((rows, p))
    XU = np.column_stack([Z, Z @ rng.standard_normal(p) + 1e-3 * rng.standard_normal(rows)])
    R = np.triu(lapack.dgeqrf(XU)[0][: p + 1])
    return XU, R, lapack.dtrtrs(R[:p, :p], R[:p, p])[0]


NOISE_3_1 = [1e-3, 0, 0, 1e-4]  # Table 3.1, read as standard deviations


def table_3_1(seed: int, noise=NOISE_3_1) -> Trajectory:
    """The linear robot (3.31) under the gain (3.35), 460 samples of U(-0.5, 0.5) excitation
    and measurement noise ``noise`` (Table 3.1's setting, linearized)."""
    v = signals.uniform(1, 460, -0.5, 0.5, rng=seed)
    return simulate(LinearPlant(A1, B1, 0.1), F1, v, np.zeros(4), noise_std=noise,
                    rng=seed + 10_000)
