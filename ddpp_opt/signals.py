"""Excitation signals ``v`` for (1.2): uniform, Gaussian, linear chirp and PRBS.

Every generator returns an ``m x K`` array (channels x samples). The random ones take
``rng: int | numpy.random.Generator | None`` and never touch numpy's global random state; the
chirp is deterministic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .errors import DimensionError, InvalidParameterError, NonFiniteError
from .validate import as_float, as_int, as_rng, as_vector

__all__ = ["chirp", "gaussian", "prbs", "uniform"]

# Feedback taps (1-based) of maximum-length Fibonacci LFSRs, x^n + x^tap + 1 style polynomials
# (Xilinx XAPP052). Order n gives period 2^n - 1.
_TAPS = {2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
         9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
         14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4)}


MAX_ENTRIES = 10**8
"""Largest signal (channels x samples) a generator returns (800 MB of float64)."""


def _size(m: Any, K: Any, K_min: int = 1) -> tuple[int, int]:
    """Checked channel and sample counts: positive integers with ``m * K <= MAX_ENTRIES``."""
    m, K = as_int("m", m, lo=1), as_int("K", K, lo=K_min)
    if m * K > MAX_ENTRIES:
        raise InvalidParameterError(f"K: expected m * K <= {MAX_ENTRIES:.0e} entries, got "
                                    f"m = {m}, K = {K}")
    return m, K


def _finite(out: np.ndarray, names: str) -> np.ndarray:
    """The signal, unless its parameters made it overflow."""
    if not np.isfinite(out).all():
        raise NonFiniteError(f"{names}: the signal overflows the float range; use smaller "
                             "values")
    return out


def _per_channel(name: str, value: Any, m: int) -> np.ndarray:
    arr = as_vector(name, value)
    if arr.size == 1:
        return np.full(m, arr[0])
    if arr.size != m:
        raise DimensionError(f"{name}: expected a scalar or {m} values (one per channel), "
                             f"got {arr.size}")
    return arr


def uniform(m: int, K: int, low: Any = -1.0, high: Any = 1.0, *,
            rng: int | np.random.Generator | None = None) -> np.ndarray:
    """Independent samples of ``U(low, high)`` (e.g. ``U(-0.02, 0.02)`` of section 2.3).

    Parameters
    ----------
    m, K : int
        Number of channels and of samples.
    low, high : float or array_like of shape (m,)
        Bounds, per channel if given as vectors (section 3.3.2 uses ``U(-0.5, 0.5)`` and
        ``U(-0.1, 0.1)`` for ``v1`` and ``v2``).
    rng : int, numpy.random.Generator or None

    Returns
    -------
    ndarray, shape (m, K)

    Raises
    ------
    InvalidParameterError
        ``low > high`` in some channel, or bad ``m``, ``K``, ``rng``.
    """
    m, K = _size(m, K)
    lo, hi = _per_channel("low", low, m), _per_channel("high", high, m)
    if (lo > hi).any():
        raise InvalidParameterError(f"low: expected low <= high, got low={lo.tolist()}, "
                                    f"high={hi.tolist()}")
    gen = as_rng("rng", rng)
    with np.errstate(over="ignore", invalid="ignore"):
        return _finite(lo[:, None] + (hi - lo)[:, None] * gen.random((m, K)), "low, high")


def gaussian(m: int, K: int, std: Any = 1.0, mean: Any = 0.0, *,
             rng: int | np.random.Generator | None = None) -> np.ndarray:
    """Independent samples of ``N(mean, std^2)`` (e.g. ``N(0, 0.1^2)`` of Fig. 2.4).

    Parameters
    ----------
    m, K : int
        Number of channels and of samples.
    std, mean : float or array_like of shape (m,)
        Standard deviation (>= 0) and mean, per channel if given as vectors.
    rng : int, numpy.random.Generator or None

    Returns
    -------
    ndarray, shape (m, K)
    """
    m, K = _size(m, K)
    sd, mu = _per_channel("std", std, m), _per_channel("mean", mean, m)
    if (sd < 0).any():
        raise InvalidParameterError(f"std: expected values >= 0, got {sd.tolist()}")
    gen = as_rng("rng", rng)
    with np.errstate(over="ignore", invalid="ignore"):
        return _finite(mu[:, None] + sd[:, None] * gen.standard_normal((m, K)), "std, mean")


def chirp(m: int, K: int, h: float, f0: float, f1: float, amplitude: Any = 1.0,
          phase: float = 0.0) -> np.ndarray:
    """Linear chirp (Fig. 3.3(b)): ``v(k) = a sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T)) + phase)``.

    ``t = k h`` for ``k = 0 ... K-1`` and ``T = (K - 1) h``, so the instantaneous frequency
    sweeps linearly from ``f0`` at the first sample to ``f1`` at the last. Deterministic.

    Parameters
    ----------
    m, K : int
        Number of channels (all get the same sweep, scaled by their amplitude) and samples.
    h : float
        Sampling period [s].
    f0, f1 : float
        Start and end frequency [Hz], ``0 <= f <= 1 / (2 h)`` (Nyquist).
    amplitude : float or array_like of shape (m,)
        Amplitude per channel.
    phase : float
        Phase at ``t = 0`` [rad].

    Returns
    -------
    ndarray, shape (m, K)
    """
    m, K = _size(m, K, 2)
    h = as_float("h", h, lo=0.0, lo_open=True)
    nyq = 0.5 / h
    f0 = as_float("f0", f0, lo=0.0, hi=nyq)
    f1 = as_float("f1", f1, lo=0.0, hi=nyq)
    amp = _per_channel("amplitude", amplitude, m)
    phase = as_float("phase", phase)
    t = h * np.arange(K)
    T = h * (K - 1)
    with np.errstate(over="ignore", invalid="ignore"):
        s = np.sin(2 * np.pi * (f0 * t + 0.5 * (f1 - f0) * t**2 / T) + phase)
        return _finite(amp[:, None] * s[None, :], "f0, f1, h")


def prbs(m: int, K: int, amplitude: Any = 1.0, *, order: int = 10, hold: int = 1,
         rng: int | np.random.Generator | None = None) -> np.ndarray:
    """Pseudo-random binary sequence: a maximum-length LFSR sequence with values ``+-a``.

    Each channel runs a Fibonacci linear-feedback shift register of ``order`` bits (period
    ``2^order - 1`` bits, ``2^(order-1)`` of them high) started from a random non-zero state
    drawn from ``rng``; every bit is held for ``hold`` samples.

    Parameters
    ----------
    m, K : int
        Number of channels and of samples.
    amplitude : float or array_like of shape (m,)
        Level ``a``: the signal takes the values ``+a`` and ``-a``.
    order : int
        Register length, 2 ... 16.
    hold : int
        Samples per bit (>= 1); a longer hold moves the power to lower frequencies.
    rng : int, numpy.random.Generator or None
        Draws the initial register states.

    Returns
    -------
    ndarray, shape (m, K)
    """
    m, K = _size(m, K)
    order = as_int("order", order, lo=2, hi=16)
    hold = min(as_int("hold", hold, lo=1), K)  # a longer hold gives the same K samples
    amp = _per_channel("amplitude", amplitude, m)
    gen = as_rng("rng", rng)
    taps = [t - 1 for t in _TAPS[order]]
    nbits = -(-K // hold)
    out = np.empty((m, nbits))
    for i in range(m):
        reg = [int(b) for b in np.binary_repr(int(gen.integers(1, 2**order)), width=order)]
        for k in range(nbits):
            out[i, k] = reg[-1]
            new = 0
            for t in taps:
                new ^= reg[t]
            reg = [new, *reg[:-1]]
    levels = 2.0 * out - 1.0
    return amp[:, None] * np.repeat(levels, hold, axis=1)[:, :K]
