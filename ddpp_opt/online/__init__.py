"""Real-time data-driven pole placement (chapter 4): the gain and model updated every sample.

:class:`OnlineEstimator` receives one sample at a time, ``update(x(k), u(k-1))``, and returns the
gain ``F(k)`` for ``u(k) = F(k) x(k) + v(k)`` and the model ``(A(k), B(k))`` (1.19). Variants:

``"algorithm1"``
    Algorithm 1 exactly: the square window ``N = n + m`` (X of (1.17) is square), solved by
    LU, ``eta = X^-1 U`` (4.2), when X is numerically nonsingular, else the previous gain and
    model are held. For the controllable canonical form ``det X != 0`` iff the rank test (4.1)
    holds (4.3).
``"window-ls"``, ``"window-tls"``
    A sliding window of ``window`` transitions (optionally FIR-prefiltered, (3.11)), solved by
    least squares or total least squares (3.7)-(3.8).
``"forgetting-ls"``, ``"forgetting-tls"``
    Exponentially weighted least squares / TLS with forgetting factor ``forgetting``.

Recommended: ``"window-tls"`` with its defaults (N = 200, the history check, the innovation
gate). On the chapter-4 robot with noise on the angles, the square window of Algorithm 1 is
conditioned around 1e7 and yields destabilizing gains; least squares over a long window is
biased by the noise in X (errors in variables) towards a destabilizing gain; TLS over a long
window is consistent enough and stays stable. The forgetting variant is as accurate at the
end but slow to forget the large nonlinear start-up transient (its weight decays as
``lambda^k`` while its amplitude is 100 times larger), so its gain is off by 60-110 % for the
first 10 s; a sliding window drops it after N samples.

Data. A transition ``z_j = [x(j); u(j); x(j+1)]`` contributes the n rows ``z_j^T L_i``
(i = 1 ... n) to ``[X U]`` of (1.17)-(1.18), with fixed matrices ``L_i`` built once from
``(A_d, B_d)`` (a preallocated index map). So ``[X U] = Z L`` for the window's rows Z (one
matmul into a preallocated block, rows permuted), and the R factor of ``[X U]`` follows from the
``(2n+m) x (2n+m)`` R factor of the window: ``R = qr(qr(Z) L)``. The forgetting variant updates
R in place by one QR of ``[sqrt(lambda) R; z^T L]``. LAPACK is called directly
(``scipy.linalg.lapack``), the condition number is LAPACK's 1-norm estimate (``dgecon`` /
``dtrcon``), and TLS is inverse iteration on R warm-started from the previous sample instead of
an SVD. Nothing but a few small temporaries is allocated per sample.

Safeguards. A candidate is rejected and the previous gain and model are held when there are too
few samples (``warmup``), X is numerically singular (``singular``: reciprocal condition below
``p eps``, the floating-point reading of ``rank(X) == n N`` in Algorithm 1) or ill-conditioned
(``ill_conditioned``: ``cond > cond_max``), T of (1.19) is singular (``singular_T``), a sample
is non-finite (``nonfinite``: a dropped sample; the feedback then uses the model's one-step
prediction), a sample's prediction error is far beyond its running RMS (``outlier``: a sensor
burst), or an independent check says the new gain is destabilizing (``unstable``:
``rho(A_ref + B_ref F) >= rho_max``). The model identified from the same window cannot serve as
that check, since ``eig(A + B F) = eig(A_d)`` holds for it by construction (1.19);
``check="history"`` uses a least-squares fit of ``[A B]`` over a longer, exponentially weighted
history (factor ``history``), ``check="previous"`` the previously accepted model. Every hold is
counted by kind (:attr:`OnlineEstimator.hold_counts`); no non-finite gain is ever returned.

Offsets (``offset=True | "auto"``, issue 11). Data that do not sit at an equilibrium at the
origin (sensor bias, a constant disturbance, an operating point other than 0) come from an affine
plant ``x(k+1) = A x(k) + B u(k) + c``. The identity (1.15) then gains the n unknowns
``g = T c``: every row ``(i, j)`` of (1.17) gets the free constant ``g_i``. For a (weighted) least
squares problem ``min sum_j w_j (a_j^T theta + g)^2`` the intercept is ``g = -abar^T theta`` with
the weighted mean ``abar = sum_j w_j a_j / sum_j w_j`` (set the derivative in g to 0), and
substituting it leaves ``min sum_j w_j ((a_j - abar)^T theta)^2``: weighted centring eliminates
the intercept exactly (the Frisch-Waugh-Lovell theorem, weighted form; e.g. A. Bjorck, *Numerical
Methods for Least Squares Problems*, SIAM 1996, sec. 2.7.1). For TLS the column of ones is known
exactly and is projected out the same way (mixed LS-TLS: S. Van Huffel and J. Vandewalle,
*The Total Least Squares Problem*, SIAM 1991, sec. 3.5). Since each row of ``[X U]`` is linear in
``z_j``, centring ``z_j`` centres every row, so every variant keeps the factor of ``[1, z_j]``
(the ones first): with ``[1, Z] = Q R_a``, ``R_a[1:, 1:]`` is the factor of the centred Z
(``R_a[0, 1:] / R_a[0, 0]`` is the mean) and ``R = qr(R_a[1:, 1:] L)`` as above. The sliding
window re-factors its ``N x (2n+m+1)`` rows, the forgetting variant updates ``R_a`` by one QR of
``[sqrt(lambda) R_a; 1, z^T]`` (weights ``w_j = lambda^(k-j)``: exponentially weighted means),
Algorithm 1 solves the square ``n (n+m)`` system of the last ``n + m`` rows of ``R_a``: its window
needs one transition more, ``N = n + m + 1`` (the centred ``N`` rows have rank ``N - 1``). The
constant is recovered as the (weighted) mean one-step residual ``c = xbar(+) - A xbar - B ubar``
and each step reports it with the equilibrium of the identified closed loop
``x* = (I - A - B F)^-1 c``, ``u* = F x*`` (:class:`OnlineStep`); the history model of the check
and the one-step predictions include the constant. ``"auto"`` re-decides on the last window of
consecutive samples by :func:`ddpp_opt.evidence.offset_test` and says so in ``OnlineStep.offset``.
``offset=False`` (the default) runs the dissertation's estimator bit for bit. The constant costs
information: within a short window a slowly moving state is nearly collinear with it. On the
chapter-4 robot (nonlinear, no offset, 6 deg start) ``algorithm1`` with ``offset=True`` diverges
within 0.12 s and the windowed TLS variants tilt to 16 deg instead of 9 at start-up (both
converge as well as without it afterwards); fit the constant only when the data are affine.

Parts. The package is a composition of small stateful parts (:mod:`.compose`): data
accumulators (:mod:`.data`), solvers and the recovery (1.19) (:mod:`.solve`), safeguards
(:mod:`.safeguards`); a variant is a named composition (:data:`VARIANTS`) and
:class:`OnlineEstimator` (:mod:`.estimator`) the front that builds it. :func:`run_online`
(:mod:`ddpp_opt.simulate`) closes the loop around a (nonlinear) plant,
:func:`tracking_errors` (:mod:`ddpp_opt.metrics`) computes the quantities of Figs. 4.2-4.5,
(2.18), (2.19), (2.21) against the plant's own linearization, and :func:`run_spec`
(:mod:`.spec`) runs the TOML specification of ``ddpp online``.
"""

from __future__ import annotations

from ..metrics import tracking_errors
from ..regression.two_step import ideal_gain
from ..simulate import OnlineRun, measurement_noise, run_online
from .compose import CHECKS, OFFSETS, Options, Pipeline, Variant, build
from .compose import VARIANTS as _VARIANTS
from .estimator import HOLD_REASONS, OnlineEstimator, OnlineStep
from .spec import MAX_SAMPLES, OnlineSpec, load_spec, parse_spec, run_spec, summarize

__all__ = [
    "CHECKS",
    "COMPOSITIONS",
    "HOLD_REASONS",
    "MAX_SAMPLES",
    "OFFSETS",
    "VARIANTS",
    "OnlineEstimator",
    "OnlineRun",
    "OnlineSpec",
    "OnlineStep",
    "Options",
    "Pipeline",
    "Variant",
    "build",
    "ideal_gain",
    "load_spec",
    "measurement_noise",
    "parse_spec",
    "run_online",
    "run_spec",
    "summarize",
    "tracking_errors",
]

COMPOSITIONS = _VARIANTS
"""Each variant's composition (:class:`~ddpp_opt.online.compose.Variant`), by name."""
VARIANTS = tuple(_VARIANTS)
"""Estimator variants (see the module docstring)."""
