"""The TOML specification of ``ddpp online``: one frozen dataclass per table, and its runs.

Layout: ``[plant]`` (:class:`ddpp_opt.spec.PlantSpec`, a mechanics preset simulated
nonlinearly), ``[experiment]`` (:class:`ExperimentSpec`) and one ``[[run]]`` table per run
(:class:`RunSpec`, with an optional ``burst`` table, :class:`BurstSpec`). Each ``from_toml``
validates its table (messages name the key, e.g. ``run[2].variant``). :func:`run_spec` runs
every run next to its ideal-gain reference; :func:`summarize` gives the ``--json`` numbers.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import DimensionError, InvalidParameterError, SpecError
from ..metrics import tracking_errors
from ..regression.two_step import ideal_gain
from ..simulate import OnlineRun, measurement_noise, run_online
from ..spec import MODEL_SIZES, PlantSpec
from ..validate import as_poles, read_toml, spec_get, spec_number, spec_unknown
from .compose import VARIANTS
from .estimator import OnlineEstimator

__all__ = ["BurstSpec", "ExperimentSpec", "MAX_SAMPLES", "OnlineSpec", "RunSpec", "load_spec",
           "parse_spec", "run_spec", "summarize"]

MAX_SAMPLES = 10**6
"""Longest online run (samples) a spec may ask for."""
_X_MAX = 1e3  # a spec run stops when a state exceeds this (the robot has long fallen over)
_SPEC_KEYS = ("title", "description", "plant", "experiment", "run")
_EXPERIMENT_KEYS = ("duration", "x0", "poles", "excitation", "noise_states", "seed", "settle",
                    "last")
_RUN_KEYS = ("label", "variant", "noise_std", "options", "dropout", "burst", "seed", "offset")
_OPTION_KEYS = ("window", "prefilter", "forgetting", "cond_max", "t_cond_max", "check",
                "history", "rho_max", "gate")


def _numbers(value: Any, path: str, size: int | None = None) -> list[float]:
    if not isinstance(value, list) or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
        raise SpecError(f"{path}: expected a list of numbers, got {value!r}")
    if size is not None and len(value) != size:
        raise SpecError(f"{path}: expected {size} numbers, got {len(value)}")
    if not all(math.isfinite(v) for v in value):
        raise SpecError(f"{path}: expected finite numbers, got {value!r}")
    return [float(v) for v in value]


def _table(d: Any, keys: tuple[str, ...], path: str) -> dict[str, Any]:
    """``d`` checked to be a table with no keys outside ``keys``."""
    if not isinstance(d, dict):
        raise SpecError(f"{path or 'spec'}: expected a table, got {type(d).__name__}")
    spec_unknown(d, keys, path)
    return d


def _poles(values: list[Any], n: int) -> tuple[complex, ...]:
    poles: list[complex] = []
    for i, p in enumerate(values):
        if isinstance(p, list):
            poles.append(complex(*_numbers(p, f"experiment.poles[{i}]", 2)))
        elif isinstance(p, (int, float)) and not isinstance(p, bool):
            poles.append(complex(p))
        else:
            raise SpecError(f"experiment.poles[{i}]: expected a number or [re, im], got {p!r}")
    try:
        as_poles("experiment.poles", poles, n=n)
    except (InvalidParameterError, DimensionError) as exc:
        raise SpecError(str(exc)) from exc
    return tuple(poles)


@dataclass(frozen=True)
class ExperimentSpec:
    """The ``[experiment]`` table: ``duration`` [s], ``x0``, ``poles`` (numbers or ``[re, im]``
    pairs), ``excitation = {low, high}`` (uniform v), ``noise_states`` (the states the noise
    acts on), ``seed``, ``settle`` [s] and ``last`` [s] of the summary."""

    duration: float
    x0: tuple[float, ...]
    poles: tuple[complex, ...]
    low: float
    high: float
    noise_states: tuple[str, ...]
    seed: int
    settle: float
    last: float

    @classmethod
    def from_toml(cls, d: Any, plant: PlantSpec, path: str = "experiment") -> ExperimentSpec:
        """Validate the table for the plant (its size and sampling period); a
        :class:`~ddpp_opt.errors.SpecError` names the first bad key."""
        from ..mechanics.robot import STATES_2D, STATES_3D

        d = _table(d, _EXPERIMENT_KEYS, path)
        h, n = plant.h, plant.sizes[0]
        duration = spec_number(d, "duration", path)
        if not 10 * h <= duration <= MAX_SAMPLES * h:
            raise SpecError(f"{path}.duration: expected 10 to {MAX_SAMPLES} samples "
                            f"({10 * h:g} to {MAX_SAMPLES * h:g} s), got {duration}")
        x0 = _numbers(spec_get(d, "x0", path, list), f"{path}.x0", n)
        poles = _poles(spec_get(d, "poles", path, list), n)
        ex = dict(spec_get(d, "excitation", path, dict))
        spec_unknown(ex, ("low", "high"), f"{path}.excitation")
        low = spec_number(ex, "low", f"{path}.excitation")
        high = spec_number(ex, "high", f"{path}.excitation")
        if not low <= high:
            raise SpecError(f"{path}.excitation.high: expected high >= low, got low={low}, "
                            f"high={high}")
        states = STATES_2D if n == 4 else STATES_3D
        noise_states = spec_get(d, "noise_states", path, list, list(states))
        for i, s in enumerate(noise_states):
            if s not in states:
                raise SpecError(f"{path}.noise_states[{i}]: unknown state {s!r}; valid: "
                                f"{', '.join(states)}")
        return cls(duration, tuple(x0), poles, low, high, tuple(noise_states),
                   spec_number(d, "seed", path, 0, lo=0, integer=True),
                   spec_number(d, "settle", path, 1.0, lo=0.0),
                   spec_number(d, "last", path, 5.0, lo=0.0, lo_open=True))

    def to_dict(self) -> dict[str, Any]:
        """The table as JSON-ready values (the normalized dict of :func:`parse_spec`)."""
        return {"duration": self.duration, "x0": list(self.x0), "poles": list(self.poles),
                "low": self.low, "high": self.high, "noise_states": list(self.noise_states),
                "seed": self.seed, "settle": self.settle, "last": self.last}


@dataclass(frozen=True)
class BurstSpec:
    """A ``burst = {start, duration, std}`` table (times in s): extra noise on the sensors."""

    start: float
    duration: float
    std: float

    @classmethod
    def from_toml(cls, d: Any, path: str) -> BurstSpec:
        """Validate the table: each entry finite and >= 0 (else a
        :class:`~ddpp_opt.errors.SpecError` naming it)."""
        d = _table(d, ("start", "duration", "std"), path)
        return cls(*(spec_number(d, k, path, lo=0.0) for k in ("start", "duration", "std")))

    def samples(self, h: float, K: int) -> tuple[int, int, float]:
        """``(start, stop, std)`` in samples of period h, clipped to ``K + 1``."""
        b0 = min(int(round(self.start / h)), K + 1)
        return b0, min(b0 + int(round(self.duration / h)), K + 1), self.std


@dataclass(frozen=True)
class RunSpec:
    """A ``[[run]]`` table: ``label``, ``variant``, ``noise_std`` (one value for the
    experiment's ``noise_states`` or one per state), ``options`` (estimator options),
    ``dropout``, ``burst``, ``seed`` and ``offset`` (as :class:`OnlineEstimator`)."""

    label: str
    variant: str
    noise_std: float | tuple[float, ...]
    options: tuple[tuple[str, Any], ...]
    dropout: float
    burst: BurstSpec | None
    seed: int
    offset: bool | str

    @classmethod
    def from_toml(cls, r: Any, path: str, experiment: ExperimentSpec, samples: int,
                  n: int) -> RunSpec:
        """Validate one run (a :class:`~ddpp_opt.errors.SpecError` names the first bad key);
        the estimator checks its options (values, and whether the variant has them)."""
        r = _table(r, _RUN_KEYS, path)
        variant = spec_get(r, "variant", path, str)
        if variant not in VARIANTS:
            raise SpecError(f"{path}.variant: unknown variant {variant!r}; valid: "
                            f"{', '.join(VARIANTS)}")
        label = spec_get(r, "label", path, str, variant)
        raw_noise = spec_get(r, "noise_std", path, (float, list), 0.0)
        if isinstance(raw_noise, list):
            noise: float | tuple[float, ...] = tuple(
                _numbers(raw_noise, f"{path}.noise_std", n))
        else:
            noise = raw_noise
            spec_number(r, "noise_std", path, 0.0)  # finite; the sign is checked below
        if (min(noise) if isinstance(noise, tuple) else noise) < 0:
            raise SpecError(f"{path}.noise_std: expected values >= 0, got {raw_noise!r}")
        options = dict(spec_get(r, "options", path, dict, {}))
        spec_unknown(options, _OPTION_KEYS, f"{path}.options")
        for key in ("window", "prefilter"):  # sizes of preallocated buffers
            if key in options:
                spec_number(options, key, f"{path}.options", lo=1, hi=samples, integer=True)
        dropout = spec_number(r, "dropout", path, 0.0, lo=0.0)
        if not dropout < 1:
            raise SpecError(f"{path}.dropout: expected a fraction in [0, 1), got {dropout}")
        burst = spec_get(r, "burst", path, dict, None)
        burst = None if burst is None else BurstSpec.from_toml(burst, f"{path}.burst")
        seed = spec_number(r, "seed", path, experiment.seed, lo=0, integer=True)
        offset = spec_get(r, "offset", path, (bool, str), False)
        if isinstance(offset, str) and offset != "auto":
            raise SpecError(f'{path}.offset: expected true, false or "auto", got {offset!r}')
        try:
            OnlineEstimator(experiment.poles, variant, offset=offset, **options)
        except (InvalidParameterError, DimensionError) as exc:
            raise SpecError(f"{path}.options: {exc}") from exc
        return cls(label, variant, noise, tuple(options.items()), dropout, burst, seed, offset)

    def estimator(self, poles: Any) -> OnlineEstimator:
        """The run's estimator for the experiment's poles."""
        return OnlineEstimator(poles, self.variant, offset=self.offset, **dict(self.options))

    def to_dict(self) -> dict[str, Any]:
        """The table as JSON-ready values (the normalized dict of :func:`parse_spec`)."""
        return {"label": self.label, "variant": self.variant,
                "noise_std": (list(self.noise_std) if isinstance(self.noise_std, tuple)
                              else self.noise_std),
                "options": dict(self.options), "dropout": self.dropout,
                "burst": None if self.burst is None else asdict(self.burst),
                "seed": self.seed, "offset": self.offset}


@dataclass(frozen=True)
class OnlineSpec:
    """A whole ``ddpp online`` specification.

    Item access (``spec["runs"]``) reads the normalized dict of :meth:`to_dict`.
    """

    title: str
    source: str
    plant: PlantSpec
    experiment: ExperimentSpec
    runs: tuple[RunSpec, ...]

    @classmethod
    def from_toml(cls, raw: Any, source: str = "") -> OnlineSpec:
        """Validate a specification as read from TOML.

        Raises
        ------
        SpecError
            The first problem found, naming its key (e.g. ``run[2].variant``).
        """
        raw = _table(raw, _SPEC_KEYS, "")
        title = spec_get(raw, "title", "", str, Path(source).stem or "online")
        plant = PlantSpec.from_toml(spec_get(raw, "plant", "", dict), "plant", linear=False)
        exp = ExperimentSpec.from_toml(spec_get(raw, "experiment", "", dict), plant)
        samples = int(round(exp.duration / plant.h))
        runs = spec_get(raw, "run", "", list)
        if not runs:
            raise SpecError("run: expected at least one [[run]] table")
        n = MODEL_SIZES[plant.model or ""][0]
        parsed = tuple(RunSpec.from_toml(r, f"run[{i}]", exp, samples, n)
                       for i, r in enumerate(runs))
        return cls(title, source, plant, exp, parsed)

    def to_dict(self) -> dict[str, Any]:
        """The normalized dict (``title``, ``source``, ``plant``, ``experiment``, ``runs``)."""
        return {"title": self.title, "source": self.source, "plant": self.plant.to_dict(),
                "experiment": self.experiment.to_dict(),
                "runs": [r.to_dict() for r in self.runs]}

    def __getitem__(self, key: str) -> Any:
        """``spec[key]``: the entry of :meth:`to_dict` (the dict view of earlier versions)."""
        return self.to_dict()[key]


def load_spec(path: str | Path) -> OnlineSpec:
    """Read and validate the TOML specification of ``ddpp online`` (see :func:`parse_spec`).

    Raises
    ------
    SpecError
        Unreadable file, bad TOML, or an invalid entry (the message names the key).
    """
    return parse_spec(read_toml(path), str(path))


def parse_spec(raw: dict[str, Any], source: str = "") -> OnlineSpec:
    """Validate an online-run specification (as read from TOML): :meth:`OnlineSpec.from_toml`.

    Raises
    ------
    SpecError
        The first problem found, naming its key (e.g. ``run[2].variant``).
    """
    return OnlineSpec.from_toml(raw, source)


def _noise(r: RunSpec, ex: ExperimentSpec, states: tuple[str, ...], K: int, h: float,
           gen: np.random.Generator) -> np.ndarray:
    n = len(states)
    std = np.zeros(n)
    if isinstance(r.noise_std, tuple):
        std[:] = r.noise_std
    else:
        std[[states.index(s) for s in ex.noise_states]] = r.noise_std
    burst = None if r.burst is None else r.burst.samples(h, K)
    return measurement_noise(n, K, std, dropout=r.dropout, burst=burst, rng=gen)


def run_spec(spec: OnlineSpec) -> list[dict[str, Any]]:
    """Run every ``[[run]]`` of a parsed spec next to its ideal-gain reference run.

    Each run and its reference use the same seed: the same excitation, measurement noise,
    dropouts and bursts; the reference applies the fixed gain F0 placing the poles of the
    plant's own linearization (:func:`~ddpp_opt.regression.two_step.ideal_gain`).

    Returns
    -------
    list of dict
        Per run: the summary of ``ddpp online --json`` (see :func:`summarize`) under
        ``"summary"`` and the time series for :func:`ddpp_opt.plots.online_figures`.
    """
    plant, A, B, h, states = spec.plant.build()
    ex = spec.experiment
    poles = list(ex.poles)
    F0 = ideal_gain(A, B, poles)
    K = int(round(ex.duration / h))
    out = []
    for r in spec.runs:
        g_v, g_noise = np.random.default_rng(r.seed).spawn(2)
        v = g_v.uniform(ex.low, ex.high, (B.shape[1], K))
        eps = _noise(r, ex, states, K, h, g_noise)
        x0 = list(ex.x0)
        run = run_online(plant, r.estimator(poles), v, x0, noise=eps, x_max=_X_MAX)
        ideal = run_online(plant, None, v, x0, noise=eps, F=F0, x_max=_X_MAX)
        err = tracking_errors(run, A, B, F0, poles)
        summary = summarize(run, ideal, err, F0, states, h, ex.settle, ex.last)
        d = r.to_dict()
        summary = {"label": r.label, "variant": r.variant, "noise_std": d["noise_std"],
                   **summary, "options": d["options"], "dropout": r.dropout,
                   "burst": d["burst"], "seed": r.seed, "offset": r.offset}
        out.append({"summary": summary, "label": r.label, "states": list(states),
                    "t": h * np.arange(run.steps + 1), "x": run.x, "u": run.u, "F": run.F,
                    "F0": F0, "x_ideal": ideal.x[:, : run.steps + 1], "held_k":
                    np.flatnonzero(~run.accepted), **err})
    return out


def summarize(run: OnlineRun, ideal: OnlineRun, err: dict[str, np.ndarray], F0: np.ndarray,
              states: tuple[str, ...], h: float, settle: float = 1.0,
              last: float = 5.0) -> dict[str, Any]:
    """The acceptance numbers of one run (the ``ddpp online --json`` fields).

    ``state_rms_last`` is ``sqrt(mean ||x(k)||^2)`` of the true state over the last ``last``
    seconds (the same window of the ideal-gain run for ``state_rms_ideal_last``; None for a
    run that diverged, see ``diverged_k``);
    ``rho_true_max_settled`` the largest ``rho(A + B F(k))`` (2.21) of the true linearization
    from ``settle`` seconds on; ``final_F_rel_error`` ``||F(K-1) - F0|| / ||F0||``;
    ``nonfinite`` the number of non-finite gains or inputs emitted (always 0);
    ``held`` the hold events by kind; ``final`` the (2.18)-(2.19) errors of the last step.
    """
    K = run.steps
    n_last = max(1, int(round(last / h)))

    def rms(x: np.ndarray) -> float:  # sqrt(mean ||x(k)||^2) over the last n_last samples
        return float(np.sqrt(np.mean(np.sum(x[:, -n_last:] ** 2, axis=0))))

    k_settle = int(round(settle / h))
    tilt = states.index("theta_b") if "theta_b" in states else None
    return {
        "steps": K,
        "first_update_k": run.first_update_k,
        "max_tilt_deg": (float(np.rad2deg(np.max(np.abs(run.x[tilt])))) if tilt is not None
                         else None),
        "state_rms_last": rms(run.x) if run.diverged_k is None else None,
        "state_rms_ideal_last": rms(ideal.x) if ideal.diverged_k is None else None,
        "rho_true_max_settled": (float(np.max(err["rho"][k_settle:])) if K > k_settle
                                 else None),
        "final_F_rel_error": float(err["F_err"][-1] / np.linalg.norm(F0, 2)),
        "nonfinite": int(np.sum(~np.isfinite(run.F).all(axis=(0, 1)))
                         + np.sum(~np.isfinite(run.u).all(axis=0))),
        "held": dict(run.hold_counts),
        "updates": int(run.accepted.sum()),
        "diverged_k": run.diverged_k,
        "final": {"dA": float(err["dA"][-1]), "dB": float(err["dB"][-1]),
                  "dlambda": float(err["dlambda"][-1])},
        "wall_s": run.wall_s,
    }
