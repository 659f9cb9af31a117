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

__all__ = ["MAX_MAGNITUDE", "Trajectory", "load", "load_csv", "load_npz"]

MAX_MAGNITUDE = 1e150
"""Largest magnitude a Trajectory accepts: squares and sums of products of larger values
overflow float64 (about 1.8e308) in the regression and in the rank test (4.1)."""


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
    InvalidParameterError
        Values larger in magnitude than :data:`MAX_MAGNITUDE` (they would overflow).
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
        for name, arr in (("x", x), ("u", u), ("v", v), ("x_true", xt)):
            big = 0.0 if arr is None or arr.size == 0 else float(np.nanmax(np.abs(arr),
                                                                         initial=0.0))
            if big > MAX_MAGNITUDE:
                raise InvalidParameterError(
                    f"{name}: values up to {big:.3g} exceed {MAX_MAGNITUDE:.0e}; products of "
                    "such data overflow the regression and its rank test (4.1): rescale the data")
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


_NPZ_MEMBERS = ("x", "u", "v", "x_true", "h", "state_names", "input_names", "meta")
_NPZ_MAX_BYTES = 2**31  # 2 GiB: a declared shape beyond this is rejected before reading


def _npz_headers(path: str | Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shapes and dtypes of the members of an NPZ file, read from their headers only.

    Rejects what :func:`numpy.load` would turn into an obscure error or a huge allocation:
    not a zip archive, members that are not ``.npy`` arrays, declared shapes larger than the
    stored data (truncated or forged headers).
    """
    import zipfile

    from numpy.lib import format as npformat

    out = {}
    with zipfile.ZipFile(path) as zf:
        for info in zf.infolist():
            name = info.filename
            if not name.endswith(".npy"):
                raise InvalidParameterError(f"path: NPZ file {path}: member {name!r} is not "
                                            "a .npy array")
            with zf.open(info) as fh:
                version = npformat.read_magic(fh)
                if version not in ((1, 0), (2, 0)):
                    raise ValueError(f"member {name!r} has .npy format version {version}")
                read = (npformat.read_array_header_1_0 if version == (1, 0)
                        else npformat.read_array_header_2_0)
                shape, _fortran, dtype = read(fh, max_header_size=10_000)
            size = int(np.prod(shape, dtype=object)) * dtype.itemsize
            if dtype.hasobject or size > min(_NPZ_MAX_BYTES, max(info.file_size, 0) + 1024):
                raise InvalidParameterError(
                    f"path: NPZ file {path}: member {name!r} declares shape {shape} of "
                    f"{dtype} ({size} bytes) but stores {info.file_size} bytes")
            out[name[:-4]] = (shape, dtype)
    return out


def load_npz(path: str | Path) -> Trajectory:
    """Read a trajectory written by :meth:`Trajectory.save` (``.npz``, no pickle).

    Every member is checked before it is used: ``x``, ``u`` (required), ``v``, ``x_true``
    numeric arrays, ``h`` a positive real scalar, ``state_names``/``input_names`` 1-D string
    arrays, ``meta`` a JSON object; other members are rejected.

    Raises
    ------
    InvalidParameterError
        Unreadable, truncated or corrupted file, a ``.npy`` file, a member of the wrong kind
        or an unknown member (the message names the file and the member).
    DimensionError, NonFiniteError
        Inconsistent shapes or non-finite values (as :class:`Trajectory`).
    """
    d = _read_npz(path)
    for key in ("x", "u"):
        if key not in d:
            raise InvalidParameterError(f"path: NPZ file {path} has no array '{key}'")
    h = None
    if "h" in d:
        hv = d["h"]
        if hv.shape != () or hv.dtype.kind not in "iuf":
            raise InvalidParameterError(f"h: NPZ file {path}: expected a real scalar, got "
                                        f"shape {hv.shape} and dtype {hv.dtype}")
        h = as_float(f"{path}[h]", hv.item(), lo=0.0, lo_open=True)
    names = {}
    for key in ("state_names", "input_names"):
        arr = d.get(key)
        if arr is not None and (arr.ndim != 1 or arr.dtype.kind != "U"):
            raise InvalidParameterError(f"{key}: NPZ file {path}: expected a 1-D string array, "
                                        f"got shape {arr.shape} and dtype {arr.dtype}")
        names[key] = () if arr is None else tuple(str(v) for v in arr)
    arrays: dict[str, Any] = {
        k: as_matrix(f"{path}[{k}]", d[k], allow_nan=k == "x", allow_vector=k in ("u", "v"))
        if k in d else None for k in ("x", "u", "v", "x_true")}
    return Trajectory(arrays["x"], arrays["u"], arrays["v"], h, arrays["x_true"],
                      names["state_names"], names["input_names"], _npz_meta(d, path))


def _read_npz(path: str | Path) -> dict[str, np.ndarray]:
    """The members of an NPZ file (headers checked first, :func:`_npz_headers`); only the
    members of :data:`_NPZ_MEMBERS`."""
    import zipfile
    import zlib

    try:
        headers = _npz_headers(path)
        with np.load(path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
    except InvalidParameterError:
        raise
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error,
            MemoryError, UnicodeDecodeError, NotImplementedError, RuntimeError) as exc:
        # zipfile: unsupported compression (NotImplementedError), encrypted (RuntimeError)
        reason = str(exc) or type(exc).__name__
        raise InvalidParameterError(f"path: cannot read NPZ file {path}: {reason}") from exc
    unknown = sorted(set(d) - set(_NPZ_MEMBERS))
    if unknown or set(d) != set(headers):
        raise InvalidParameterError(f"path: NPZ file {path} has unknown member(s) {unknown}; "
                                    f"valid: {', '.join(_NPZ_MEMBERS)}")
    return d


def _npz_meta(d: dict[str, np.ndarray], path: str | Path) -> dict[str, Any]:
    """The ``meta`` member: a JSON object string (``{}`` when absent)."""
    if "meta" not in d:
        return {}
    try:
        meta = json.loads(str(d["meta"].item()) if d["meta"].shape == () else "?")
    except (json.JSONDecodeError, ValueError) as exc:
        raise InvalidParameterError(f"meta: NPZ file {path}: expected a JSON object "
                                    "string") from exc
    if not isinstance(meta, dict):
        raise InvalidParameterError(f"meta: NPZ file {path}: expected a JSON object, got "
                                    f"{type(meta).__name__}")
    return meta


_CSV_PREFIXES = ("x", "u", "v", "xtrue")


def load_csv(
    path: str | Path,
    *,
    states: list[str] | None = None,
    inputs: list[str] | None = None,
    h: float | None = None,
) -> Trajectory:
    """Read a CSV file with one row per sample and a header of channel names.

    Columns are recognised by prefix: ``x:NAME`` states, ``u:NAME`` inputs, ``v:NAME``
    excitation, ``xtrue:NAME`` noise-free states, ``t`` time (gives ``h``; the samples must be
    evenly spaced). Files without prefixes name their columns through ``states`` and
    ``inputs`` (other columns are then ignored). With prefixes, every header cell must be
    recognised: an unknown column (``X:b``, ``time``) is an error, never dropped; a duplicate
    column is always an error. The file must be UTF-8 (a byte-order mark is allowed). The
    input columns of the last row may be empty (``u`` has one sample fewer than ``x``); an
    empty state cell is a dropped sample (NaN).

    Raises
    ------
    InvalidParameterError
        Unreadable or non-UTF-8 file, unknown/duplicate/empty column names, no state or input
        columns, rows of unequal length, bad numbers, unevenly spaced ``t``.
    """
    header, body = _read_csv(path)
    if states is None and inputs is None and any(
            c.partition(":")[0] in _CSV_PREFIXES and ":" in c for c in header):
        _check_prefixed(header, path)  # every column must be recognised
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise InvalidParameterError(f"path: CSV file {path} has duplicate column(s) {dup}")
    data = _csv_numbers(header, body, path)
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
    if h is None and "t" in col:
        h = _step_from_time(col["t"], path)
    return Trajectory(x, u[:, :-1], None if v is None else v[:, :-1], h,
                      xt, tuple(snames), tuple(inames))


def _read_csv(path: str | Path) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """The header (stripped cells) and the non-empty rows with their line numbers; at least
    two rows, each as long as the header."""
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise InvalidParameterError(f"path: cannot read CSV file {path}: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise InvalidParameterError(f"path: CSV file {path} is not UTF-8 text (byte "
                                    f"{exc.start}: {exc.reason})") from exc
    except csv.Error as exc:
        raise InvalidParameterError(f"path: CSV file {path} is not valid CSV: {exc}") from exc
    if len(rows) < 3:
        raise InvalidParameterError(f"path: CSV file {path} needs a header and >= 2 data rows")
    header = [c.strip() for c in rows[0]]
    body = [(i + 2, r) for i, r in enumerate(rows[1:]) if any(c.strip() for c in r)]
    if len(body) < 2:
        raise InvalidParameterError(f"path: CSV file {path} needs a header and >= 2 data rows "
                                    f"(it has {len(body)} non-empty rows)")
    for line, r in body:
        if len(r) != len(header):
            raise InvalidParameterError(
                f"path: CSV file {path} has rows of unequal length: line {line} has {len(r)} "
                f"cells, the header {len(header)}")
    return header, body


def _check_prefixed(header: list[str], path: str | Path) -> None:
    """Every column of a prefixed header is ``t`` or ``PREFIX:NAME``."""
    for c in header:
        prefix, sep, rest = c.partition(":")
        if not (c == "t" or (sep and prefix in _CSV_PREFIXES and rest)):
            raise InvalidParameterError(
                f"path: CSV file {path} has an unknown column {c!r}; expected 't', "
                "'x:NAME', 'u:NAME', 'v:NAME' or 'xtrue:NAME' (prefixes are lower case)")


def _csv_numbers(header: list[str], body: list[tuple[int, list[str]]],
                 path: str | Path) -> np.ndarray:
    """The cells as floats (an empty cell is NaN), samples x columns."""
    data = np.empty((len(body), len(header)))
    for k, (line, r) in enumerate(body):
        for j, c in enumerate(r):
            try:
                data[k, j] = float(c) if c.strip() else np.nan
            except ValueError:
                raise InvalidParameterError(
                    f"path: CSV file {path} has a non-numeric cell {c[:30]!r} at line {line}, "
                    f"column {header[j]!r}") from None
    return data


def _step_from_time(t: np.ndarray, path: str | Path) -> float:
    """The sampling period of an evenly spaced, increasing time column."""
    dt = np.diff(t)
    if not np.isfinite(t).all() or not (dt > 0).all():
        raise InvalidParameterError(
            f"t: CSV file {path}: expected finite, increasing times in column 't'")
    h = float(np.median(dt))
    if np.max(np.abs(dt - h)) > 1e-3 * h + 8 * np.finfo(float).eps * np.max(np.abs(t)):
        raise InvalidParameterError(
            f"t: CSV file {path}: expected evenly spaced times, got steps from {dt.min():.6g} "
            f"to {dt.max():.6g}")
    return h


def load(path: str | Path, **kwargs: Any) -> Trajectory:
    """Read a trajectory from ``.npz`` or ``.csv`` (see :func:`load_npz`, :func:`load_csv`)."""
    suffix = Path(path).suffix
    if suffix == ".npz":
        if any(v is not None for v in kwargs.values()):
            raise InvalidParameterError(
                f"{', '.join(sorted(kwargs))}: apply to CSV files only, not to {path}")
        return load_npz(path)
    if suffix == ".csv":
        return load_csv(path, **kwargs)
    raise InvalidParameterError(f"path: expected a .npz or .csv file, got {path}")
