"""The one place where user input is checked and converted.

Every public function of ddpp_opt passes its arguments through these helpers, so that a bad
input always raises a :class:`~ddpp_opt.errors.DDPPError` subclass whose message names the
argument, says what was expected and what was received.
"""

from __future__ import annotations

import math
import numbers
import warnings
from collections.abc import Sequence
from typing import Any

import numpy as np

from .errors import (
    DimensionError,
    InvalidParameterError,
    NonFiniteError,
    SpecError,
    UncontrollableError,
)

__all__ = [
    "OFFSET_LEVELS",
    "as_float",
    "as_int",
    "as_matrix",
    "as_offset",
    "as_poles",
    "as_rng",
    "as_vector",
    "check_choice",
    "check_controllable",
    "offset_level",
    "read_toml",
    "spec_get",
    "spec_indices",
    "spec_number",
    "spec_unknown",
    "spec_value",
]


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"array of shape {value.shape} and dtype {value.dtype}"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _real_array(name: str, value: Any, what: str) -> np.ndarray:
    """``value`` as a float64 array; complex, string and object input is rejected (numpy would
    drop an imaginary part with a ComplexWarning, or parse strings)."""
    kind = value.dtype.kind if isinstance(value, np.ndarray) else None
    if kind is None and not isinstance(value, (list, tuple, numbers.Real)):
        kind = np.asarray(value).dtype.kind if hasattr(value, "__array__") else None
    if kind is not None and kind not in "biuf":
        raise InvalidParameterError(
            f"{name}: expected a real numeric {what}, got {_describe(value)}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", np.exceptions.ComplexWarning)
            return np.asarray(value, dtype=float)
    except (TypeError, ValueError, np.exceptions.ComplexWarning) as exc:
        raise InvalidParameterError(
            f"{name}: expected a real numeric {what}, got {_describe(value)}"
        ) from exc


def as_matrix(
    name: str,
    value: Any,
    *,
    rows: int | None = None,
    cols: int | None = None,
    allow_nan: bool = False,
    allow_vector: bool = False,
) -> np.ndarray:
    """Return ``value`` as a 2-D float64 array, checking shape and finiteness.

    Parameters
    ----------
    name : str
        Argument name used in error messages.
    value : array_like
        The input.
    rows, cols : int, optional
        Required number of rows / columns.
    allow_nan : bool
        Accept NaN entries (infinities are still rejected). Used for logged data with dropouts.
    allow_vector : bool
        Accept a 1-D array and read it as a single row (``1 x k``).

    Raises
    ------
    DimensionError
        Wrong number of dimensions or shape.
    NonFiniteError
        NaN (unless allowed) or infinite entries.
    InvalidParameterError
        Not numeric.
    """
    arr = _real_array(name, value, "array")
    if arr.ndim == 1 and allow_vector:
        arr = arr.reshape(1, -1)
    if arr.ndim != 2:
        raise DimensionError(f"{name}: expected a 2-D array, got {arr.ndim}-D shape {arr.shape}")
    if rows is not None and arr.shape[0] != rows:
        raise DimensionError(f"{name}: expected {rows} rows, got shape {arr.shape}")
    if cols is not None and arr.shape[1] != cols:
        raise DimensionError(f"{name}: expected {cols} columns, got shape {arr.shape}")
    bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise NonFiniteError(
            f"{name}: expected finite values, found {arr[r, c]} at [{r}, {c}] "
            f"({int(bad.sum())} non-finite entries)"
        )
    return arr


def as_vector(name: str, value: Any, *, size: int | None = None, finite: bool = True) -> np.ndarray:
    """Return ``value`` as a 1-D float64 array of optional length ``size``."""
    arr = _real_array(name, value, "vector")
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise DimensionError(f"{name}: expected a 1-D vector, got shape {arr.shape}")
    if size is not None and arr.size != size:
        raise DimensionError(f"{name}: expected {size} entries, got {arr.size}")
    if finite and not np.isfinite(arr).all():
        raise NonFiniteError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


def as_poles(name: str, value: Any, *, n: int | None = None, tol: float = 1e-9) -> np.ndarray:
    """Return a self-conjugate set of poles as a complex 1-D array.

    Conjugate partners are made exactly conjugate (the pair's mean is used), real poles get a
    zero imaginary part.

    Raises
    ------
    DimensionError
        Wrong count (``n`` given) or not 1-D.
    InvalidParameterError
        Not self-conjugate within ``tol`` (relative to ``max(1, |p|)``).
    NonFiniteError
        NaN or infinite entries.
    """
    try:
        arr = np.asarray(value, dtype=complex)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(
            f"{name}: expected a sequence of real or complex poles, got {_describe(value)}"
        ) from exc
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1 or arr.size == 0:
        raise DimensionError(f"{name}: expected a non-empty 1-D sequence, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise NonFiniteError(f"{name}: expected finite poles, got {arr.tolist()}")
    if n is not None and arr.size != n:
        raise DimensionError(f"{name}: expected {n} poles (one per state), got {arr.size}")
    scale = np.maximum(1.0, np.abs(arr))
    real = np.abs(arr.imag) <= tol * scale
    out = arr.copy()
    out[real] = out[real].real
    cplx = np.flatnonzero(~real)
    used = np.zeros(arr.size, dtype=bool)
    for i in cplx:
        if used[i] or arr[i].imag < 0:
            continue
        cands = [j for j in cplx if not used[j] and j != i and arr[j].imag < 0]
        dist = [abs(arr[j] - np.conj(arr[i])) for j in cands]
        if not cands or min(dist) > tol * scale[i]:
            raise InvalidParameterError(
                f"{name}: the poles must form a self-conjugate set; {arr[i]} has no conjugate "
                f"partner in {arr.tolist()}"
            )
        j = cands[int(np.argmin(dist))]
        mean = 0.5 * (arr[i] + np.conj(arr[j]))
        out[i], out[j] = mean, np.conj(mean)
        used[i] = used[j] = True
    unpaired = [arr[k] for k in cplx if not used[k]]
    if unpaired:
        raise InvalidParameterError(
            f"{name}: the poles must form a self-conjugate set; {unpaired[0]} has no conjugate "
            f"partner in {arr.tolist()}"
        )
    return out


def as_int(name: str, value: Any, *, lo: int | None = None, hi: int | None = None) -> int:
    """Return ``value`` as an int in ``[lo, hi]`` (bounds inclusive, ``None`` = open)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise InvalidParameterError(f"{name}: expected an integer, got {_describe(value)}")
    value = int(value)
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_s = "-inf" if lo is None else str(lo)
        hi_s = "inf" if hi is None else str(hi)
        raise InvalidParameterError(f"{name}: expected an integer in [{lo_s}, {hi_s}], got {value}")
    return value


def as_float(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
) -> float:
    """Return ``value`` as a finite float in the given range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidParameterError(f"{name}: expected a real number, got {_describe(value)}")
    value = float(value)
    if not np.isfinite(value):
        raise NonFiniteError(f"{name}: expected a finite number, got {value}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        op = ">" if lo_open else ">="
        raise InvalidParameterError(f"{name}: expected a number {op} {lo}, got {value}")
    if hi is not None and value > hi:
        raise InvalidParameterError(f"{name}: expected a number <= {hi}, got {value}")
    return value


def as_rng(name: str, value: Any) -> np.random.Generator:
    """Return a ``numpy.random.Generator`` from a seed, a Generator or ``None``."""
    if isinstance(value, np.random.Generator):
        return value
    if value is None or (isinstance(value, numbers.Integral) and not isinstance(value, bool)):
        if value is not None and int(value) < 0:
            raise InvalidParameterError(f"{name}: expected a non-negative seed, got {value}")
        return np.random.default_rng(None if value is None else int(value))
    raise InvalidParameterError(
        f"{name}: expected an int seed, a numpy.random.Generator or None, got {_describe(value)}"
    )


def check_choice(name: str, value: Any, choices: Sequence[str]) -> str:
    """Check that ``value`` is one of ``choices``; the message lists the valid ones."""
    if not isinstance(value, str) or value not in choices:
        raise InvalidParameterError(
            f"{name}: unknown value {_describe(value)}; valid: {', '.join(sorted(choices))}"
        )
    return value


OFFSET_LEVELS = {False: 0, True: 1, "trend": 2}
"""The fitted terms of each explicit ``offset`` of :func:`ddpp_opt.place`, as the level the
internals use: 0 none, 1 a constant c, 2 a constant and a trend, ``c + d k / N``."""


def as_offset(name: str, value: Any, auto: bool = True) -> bool | str:
    """``value`` checked as an ``offset``: True, False (``np.bool_`` reads as bool), "trend"
    or (with ``auto``) "auto"."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, str) and (value == "trend" or (auto and value == "auto")):
        return value
    valid = "True, False, 'trend'" + (" or 'auto'" if auto else "")
    raise InvalidParameterError(f"{name}: expected {valid}, got {_describe(value)}")


def offset_level(value: Any) -> int:
    """The level (:data:`OFFSET_LEVELS`) of an explicit ``offset``, or an int level 0-2."""
    if isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        if 0 <= value <= 2:
            return int(value)
        raise InvalidParameterError(f"offset: expected a level 0, 1 or 2, got {value!r}")
    return OFFSET_LEVELS[as_offset("offset", value, auto=False)]


def check_controllable(name: str, A: np.ndarray, B: np.ndarray, *, tol: float = 1e-9) -> None:
    """Raise :class:`UncontrollableError` unless (A, B) is controllable (PBH test).

    For each eigenvalue ``s`` of ``A``, ``[A - s I, B]`` must have full row rank; the test uses
    the smallest singular value relative to the norm of ``[A, B]``, after a diagonal balancing
    of the states (``scipy.linalg.matrix_balance`` of ``[[A, B], [0, 0]]``) and every input
    column of B scaled to the norm of the balanced A (at least 1, the floor of the scale).
    Neither changes the controllability or the modes, so the test does not depend on the units
    of the channels. (Without it a stiff continuous plant with the states in ill-matched
    units, poles -10 and -1e4, had a relative PBH value of 1e-9 and was rejected; balanced,
    2.6e-6.)
    """
    from scipy.linalg import matrix_balance

    n, m = B.shape
    if np.isfinite(A).all() and np.isfinite(B).all():
        S = np.zeros((n + m, n + m))
        S[:n, :n], S[:n, n:] = A, B
        d = matrix_balance(S, permute=False, separate=True)[1][0][:n]
        A, B = A * d[None, :] / d[:, None], B / d[:, None]
        a, nb = max(1.0, float(np.linalg.norm(A, 2))), np.linalg.norm(B, axis=0)
        B = B * np.where(nb > 0, a / np.where(nb > 0, nb, 1.0), 1.0)
    scale = max(1.0, float(np.linalg.norm(np.hstack([A, B]), 2)))
    lam = np.linalg.eigvals(A)
    M = np.concatenate([A[None] - lam[:, None, None] * np.eye(n)[None],
                        np.broadcast_to(B.astype(complex), (n,) + B.shape)], axis=2)
    smin = np.linalg.svd(M, compute_uv=False)[:, -1]  # one batched SVD for all modes
    bad = np.flatnonzero(smin <= tol * scale)
    if bad.size:
        s, sv = lam[bad[0]], smin[bad[0]]
        raise UncontrollableError(
            f"{name}: the pair is not controllable; the mode at {s:.6g} cannot be moved "
            f"(PBH: smallest singular value {sv:.3g} of the balanced pair, relative "
            f"{sv / scale:.3g} <= {tol:g})"
        )


def spec_get(d: dict[str, Any], key: str, path: str, kind: Any, default: Any = ...) -> Any:
    """``d[key]`` of a TOML specification, checked against ``kind`` (a type or tuple).

    ints are accepted where floats are expected; bools are never taken for ints. A missing key
    without ``default`` or a wrong type raises :class:`~ddpp_opt.errors.SpecError` naming
    ``path.key``.
    """
    full = f"{path}.{key}" if path else key
    if key not in d:
        if default is ...:
            raise SpecError(f"{full}: missing required key")
        return default
    value = d[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        names = " or ".join(k.__name__ for k in kinds)
        raise SpecError(f"{full}: expected {names}, got {type(value).__name__} {value!r}")
    return value


def spec_unknown(d: dict[str, Any], allowed: Sequence[str], path: str) -> None:
    """Raise :class:`~ddpp_opt.errors.SpecError` if ``d`` has keys outside ``allowed``."""
    extra = sorted(set(d) - set(allowed))
    if extra:
        raise SpecError(f"{path or 'spec'}: unknown key(s) {extra}; valid: "
                        f"{', '.join(sorted(allowed))}")


def read_toml(path: Any) -> dict[str, Any]:
    """Read a TOML specification; an unreadable file or bad TOML raises
    :class:`~ddpp_opt.errors.SpecError` with one clear line."""
    from pathlib import Path

    import tomllib

    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise SpecError(f"spec: cannot read {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise SpecError(f"spec: {path} is not UTF-8 text (byte {exc.start}: "
                        f"{exc.reason})") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"spec: {path} is not valid TOML: {exc}") from exc


def spec_number(d: dict[str, Any], key: str, path: str, default: Any = ..., *,
                lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                integer: bool = False) -> Any:
    """A finite number ``d[key]`` of a TOML specification, in ``[lo, hi]``.

    ``integer=True`` asks for an int (a float or a bool is rejected: ``5.7`` must not run as
    5, ``true`` not as 1). ``None`` as ``default`` is returned as is when the key is missing.

    Raises
    ------
    SpecError
        Missing (without ``default``), wrong type, NaN/inf or out of range; names ``path.key``.
    """
    full = f"{path}.{key}" if path else key
    value = spec_get(d, key, path, int if integer else float, default)
    if value is None and default is None and key not in d:
        return None
    return spec_value(value, full, lo=lo, hi=hi, lo_open=lo_open, integer=integer)


def spec_value(value: Any, full: str, *, lo: float | None = None, hi: float | None = None,
               lo_open: bool = False, integer: bool = False) -> Any:
    """Check one spec value (see :func:`spec_number`); ``full`` is its key path."""
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
        kind = "an integer" if integer else "a number"
        raise SpecError(f"{full}: expected {kind}, got {type(value).__name__} {value!r}")
    if not integer and not math.isfinite(value):
        raise SpecError(f"{full}: expected a finite number, got {value}")
    if (lo is not None and (value < lo or (lo_open and value == lo))) or (
            hi is not None and value > hi):
        lo_s = "-inf" if lo is None else f"{lo:g}"
        hi_s = "inf" if hi is None else f"{hi:g}"
        br = "(" if lo_open else "["
        raise SpecError(f"{full}: expected a value in {br}{lo_s}, {hi_s}], got {value}")
    return value if integer else float(value)


def spec_indices(value: Any, full: str, size: int) -> list[int]:
    """A non-empty list of distinct indices into ``range(size)`` (no negative indexing)."""
    if not isinstance(value, list) or not value:
        raise SpecError(f"{full}: expected a non-empty list of indices in [0, {size - 1}], "
                        f"got {value!r}")
    out = [spec_value(v, f"{full}[{i}]", lo=0, hi=size - 1, integer=True)
           for i, v in enumerate(value)]
    if len(set(out)) != len(out):
        raise SpecError(f"{full}: expected distinct indices, got {out}")
    return out
