"""Measured trajectories: states x time, windowing (1.9)-(1.10), NPZ and CSV input/output.

Orientation follows the dissertation: ``x`` is ``n x (K+1)`` (samples ``x(0) ... x(K)``), ``u``
is ``m x K`` (``u(0) ... u(K-1)``), so that ``x(k+1)`` follows from ``x(k)`` and ``u(k)``.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DimensionError, InvalidParameterError
from .validate import as_float, as_int, as_matrix

__all__ = ["Trajectory", "load", "load_csv", "load_npz"]


def _names(name: str, value: Any, count: int, prefix: str) -> tuple[str, ...]:
    if value is None:
        return tuple(f"{prefix}{i + 1}" for i in range(count))
    names = tuple(str(v) for v in value)
    if len(names) != count:
        raise DimensionError(f"{name}: expected {count} names, got {len(names)}: {list(names)}")
    if len(set(names)) != count:
        raise InvalidParameterError(f"{name}: names must be unique, got {list(names)}")
    return names


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A record of a plant under state feedback ``u = F x + v``.

    Parameters
    ----------
    x : array_like, shape (n, K+1)
        Measured states ``x0(0) ... x0(K)`` (states x time). NaN marks a dropped sample.
    u : array_like, shape (m, K)
        Applied inputs ``u0(0) ... u0(K-1)``.
    v : array_like, shape (m, K), optional
        External excitation (1.2), when known.
    h : float, optional
        Sampling period in seconds.
    x_true : array_like, shape (n, K+1), optional
        Noise-free states (simulations only).
    state_names, input_names : sequence of str, optional
        Channel names (default ``x1 ...``, ``u1 ...``).
    meta : dict, optional
        Free-form JSON-serialisable description (plant, seed, ...).

    Raises
    ------
    DimensionError
        Inconsistent shapes (``u`` must have one sample fewer than ``x``).
    NonFiniteError
        Infinite values anywhere, NaN in ``u`` or ``v``.
    """

    x: np.ndarray
    u: np.ndarray
    v: np.ndarray | None = None
    h: float | None = None
    x_true: np.ndarray | None = None
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        x = as_matrix("x", self.x, allow_nan=True)
        n, k1 = x.shape
        if k1 < 2:
            raise DimensionError(f"x: expected at least 2 samples (columns), got shape {x.shape}")
        u = as_matrix("u", self.u, cols=k1 - 1, allow_vector=True)
        v = None if self.v is None else as_matrix("v", self.v, rows=u.shape[0], cols=k1 - 1,
                                                  allow_vector=True)
        xt = None if self.x_true is None else as_matrix("x_true", self.x_true, rows=n, cols=k1)
        h = None if self.h is None else as_float("h", self.h, lo=0.0, lo_open=True)
        for arr in (x, u, v, xt):
            if arr is not None:
                arr.setflags(write=False)
        set_ = object.__setattr__
        set_(self, "x", x)
        set_(self, "u", u)
        set_(self, "v", v)
        set_(self, "x_true", xt)
        set_(self, "h", h)
        set_(self, "state_names", _names("state_names", self.state_names or None, n, "x"))
        set_(self, "input_names", _names("input_names", self.input_names or None, u.shape[0], "u"))
        set_(self, "meta", dict(self.meta))

    @property
    def n(self) -> int:
        """Number of states."""
        return self.x.shape[0]

    @property
    def m(self) -> int:
        """Number of inputs."""
        return self.u.shape[0]

    @property
    def K(self) -> int:
        """Number of input samples (``x`` has ``K + 1``)."""
        return self.u.shape[1]

    def window(self, start: int = 0, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Return the data blocks ``(X0, U0)`` of (1.9)-(1.10).

        ``X0 = [x0(i) x0(i+1) ... x0(i+N)]`` (n x (N+1)) and ``U0 = [u0(i) ... u0(i+N-1)]``
        (m x N), with ``i = start`` and ``N = length`` (default: all samples from ``start``).
        The print's ``x0(i+2)`` in (1.9) is a typo for ``x0(i+1)``.

        Raises
        ------
        InvalidParameterError
            ``start`` or ``length`` out of range (the message gives the valid range).
        """
        i = as_int("start", start, lo=0, hi=self.K - 1)
        N = self.K - i if length is None else as_int("length", length, lo=1, hi=self.K - i)
        return self.x[:, i : i + N + 1], self.u[:, i : i + N]

    def slice(self, start: int, stop: int) -> Trajectory:
        """Return the sub-trajectory with states ``x(start) ... x(stop)``."""
        i = as_int("start", start, lo=0, hi=self.K - 1)
        j = as_int("stop", stop, lo=i + 1, hi=self.K)

        def cut(a: np.ndarray | None, extra: int) -> np.ndarray | None:
            return None if a is None else a[:, i : j + extra]

        return Trajectory(self.x[:, i : j + 1], self.u[:, i:j], cut(self.v, 0), self.h,
                          cut(self.x_true, 1), self.state_names, self.input_names, self.meta)

    # ------------------------------------------------------------------ I/O
    def save(self, path: str | Path) -> Path:
        """Write the trajectory to ``path``; the format follows the suffix (``.npz``/``.csv``)."""
        path = Path(path)
        if path.suffix == ".npz":
            arrays: dict[str, np.ndarray] = {
                "x": self.x,
                "u": self.u,
                "state_names": np.array(self.state_names, dtype=str),
                "input_names": np.array(self.input_names, dtype=str),
                "meta": np.array(json.dumps(self.meta)),
            }
            if self.v is not None:
                arrays["v"] = self.v
            if self.x_true is not None:
                arrays["x_true"] = self.x_true
            if self.h is not None:
                arrays["h"] = np.array(self.h)
            with open(path, "wb") as fh:
                np.savez(fh, **arrays)  # type: ignore[arg-type]
        elif path.suffix == ".csv":
            self._save_csv(path)
        else:
            raise InvalidParameterError(f"path: expected a .npz or .csv file name, got {path}")
        return path

    def _save_csv(self, path: Path) -> None:
        cols: list[tuple[str, np.ndarray]] = []
        if self.h is not None:
            cols.append(("t", self.h * np.arange(self.K + 1)))
        cols += [(f"x:{s}", self.x[i]) for i, s in enumerate(self.state_names)]
        pad = np.full(1, np.nan)
        cols += [(f"u:{s}", np.concatenate([self.u[i], pad]))
                 for i, s in enumerate(self.input_names)]
        if self.v is not None:
            cols += [(f"v:{s}", np.concatenate([self.v[i], pad]))
                     for i, s in enumerate(self.input_names)]
        if self.x_true is not None:
            cols += [(f"xtrue:{s}", self.x_true[i]) for i, s in enumerate(self.state_names)]
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow([c[0] for c in cols])
            for k in range(self.K + 1):
                w.writerow(["" if np.isnan(c[1][k]) else repr(float(c[1][k])) for c in cols])


def load_npz(path: str | Path) -> Trajectory:
    """Read a trajectory written by :meth:`Trajectory.save` (``.npz``, no pickle)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InvalidParameterError(f"path: cannot read NPZ file {path}: {exc}") from exc
    for key in ("x", "u"):
        if key not in d:
            raise InvalidParameterError(f"path: NPZ file {path} has no array '{key}'")
    return Trajectory(
        d["x"], d["u"], d.get("v"), float(d["h"]) if "h" in d else None, d.get("x_true"),
        tuple(d.get("state_names", ())), tuple(d.get("input_names", ())),
        json.loads(str(d["meta"])) if "meta" in d else {},
    )


def load_csv(
    path: str | Path,
    *,
    states: list[str] | None = None,
    inputs: list[str] | None = None,
    h: float | None = None,
) -> Trajectory:
    """Read a CSV file with one row per sample and a header of channel names.

    Columns are recognised by prefix: ``x:NAME`` states, ``u:NAME`` inputs, ``v:NAME``
    excitation, ``xtrue:NAME`` noise-free states, ``t`` time (gives ``h``). Files without
    prefixes name their columns through ``states`` and ``inputs``. The input columns of the
    last row may be empty (``u`` has one sample fewer than ``x``); an empty state cell is a
    dropped sample (NaN).

    Raises
    ------
    InvalidParameterError
        Unreadable file, unknown column names, no state or input columns, bad numbers.
    """
    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InvalidParameterError(f"path: cannot read CSV file {path}: {exc}") from exc
    if len(rows) < 3:
        raise InvalidParameterError(f"path: CSV file {path} needs a header and >= 2 data rows")
    header = [c.strip() for c in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    try:
        data = np.array([[float(c) if c.strip() else np.nan for c in r] for r in body])
    except ValueError as exc:
        raise InvalidParameterError(f"path: CSV file {path} has a non-numeric cell: {exc}") from exc
    if data.ndim != 2 or data.shape[1] != len(header):
        raise InvalidParameterError(f"path: CSV file {path} has rows of unequal length")
    col = {name: data[:, i] for i, name in enumerate(header)}

    def pick(prefix: str, names: list[str] | None) -> tuple[list[str], np.ndarray | None]:
        if names is None:
            keys = [c for c in header if c.startswith(prefix + ":")]
            names = [c[len(prefix) + 1:] for c in keys]
        else:
            missing = [c for c in names if c not in col]
            if missing:
                raise InvalidParameterError(
                    f"{prefix}: column(s) {missing} not in CSV header {header}")
            keys = list(names)
        return names, (np.array([col[k] for k in keys]) if keys else None)

    snames, x = pick("x", states)
    inames, u = pick("u", inputs)
    _, v = pick("v", None)
    _, xt = pick("xtrue", None)
    if x is None or u is None:
        raise InvalidParameterError(
            f"path: CSV file {path} needs state and input columns (prefix 'x:' and 'u:' in the "
            f"header, or pass states=[...] and inputs=[...]); header is {header}")
    if h is None and "t" in col and len(col["t"]) > 1:
        h = float(np.median(np.diff(col["t"])))
    return Trajectory(x, u[:, :-1], None if v is None else v[:, :-1], h,
                      xt, tuple(snames), tuple(inames))


def load(path: str | Path, **kwargs: Any) -> Trajectory:
    """Read a trajectory from ``.npz`` or ``.csv`` (see :func:`load_npz`, :func:`load_csv`)."""
    suffix = Path(path).suffix
    if suffix == ".npz":
        return load_npz(path)
    if suffix == ".csv":
        return load_csv(path, **kwargs)
    raise InvalidParameterError(f"path: expected a .npz or .csv file, got {path}")
