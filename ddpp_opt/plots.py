"""Figures. The only module that imports matplotlib; it draws results and knows nothing of how
they were computed (it receives summaries, records and trajectories)."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["online_figures", "pole_map", "responses", "study_figures", "sweep_curves"]

LABELS = {"dlambda_Ad": r"$\delta\lambda(A_d)$", "dA": r"$\Delta A$", "dB": r"$\Delta B$",
          "dlambda_A": r"$\delta\lambda(A)$", "dG": r"$\Delta G$",
          "dF": r"$\|F - F_0\| / \|F_0\|$", "x_max": r"$\max \|x(k)\|$"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def pole_map(ax: Any, target: np.ndarray, poles: dict[str, np.ndarray], title: str = "",
             radius: float = 1.25) -> None:
    """Fig. 2.7 / 3.5 style: prescribed poles '+', obtained closed-loop poles per label.

    The view is the disc of ``radius`` around the origin (the unit circle is drawn); the
    legend counts the poles outside it.
    """
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(t), np.sin(t), color="0.8", lw=0.8)
    markers = itertools.cycle(".oxsd^v<>")
    for label, p in poles.items():
        if len(p):
            out = int(np.sum(np.abs(p) > radius))
            ax.plot(p.real, p.imag, next(markers), ms=4, mfc="none", alpha=0.6,
                    label=label + (f" ({out} outside view)" if out else ""))
    ax.set_xlim(-radius, radius)
    ax.set_ylim(-radius, radius)
    ax.plot(target.real, target.imag, "k+", ms=12, mew=2, label="prescribed")
    ax.set_xlabel("Re")
    ax.set_ylabel("Im")
    ax.set_title(title, fontsize=9)
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="lower left")


def responses(trajs: dict[str, Any], path: Path) -> Path:
    """Fig. 2.3 / 3.4 style: measured states and inputs against time, one column per run."""
    plt = _plt()
    fig, axes = plt.subplots(2, len(trajs), figsize=(5 * len(trajs), 6), squeeze=False)
    for j, (label, tr) in enumerate(trajs.items()):
        h = tr.h or 1.0
        t = h * np.arange(tr.x.shape[1])
        for i, name in enumerate(tr.state_names):
            axes[0, j].plot(t, tr.x[i], lw=0.8, label=name)
        for i, name in enumerate(tr.input_names):
            axes[1, j].plot(t[:-1], tr.u[i], lw=0.8, label=name)
        axes[0, j].set_title(label)
        axes[0, j].legend(fontsize=7)
        axes[1, j].legend(fontsize=7)
        axes[1, j].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("x")
    axes[1, 0].set_ylabel("u")
    return _save(fig, path)


def sweep_curves(summary: list[dict[str, Any]], parameter: str, path: Path,
                 subsystem: str) -> Path:
    """Fig. 2.6 style: median (and interquartile band) of each metric against the sweep."""
    plt = _plt()
    shown = [k for k in LABELS if any(k in r["median"] for r in summary)]
    fig, axes = plt.subplots(1, len(shown), figsize=(4 * len(shown), 3.5), squeeze=False)
    axes = axes[0]
    labels = list(dict.fromkeys(r["label"] for r in summary))
    for ax, metric in zip(axes, shown):
        for label in labels:
            rows = [r for r in summary if r["label"] == label and r["subsystem"] == subsystem]
            x = np.array([r["sweep"] for r in rows], float)
            med = np.array([r["median"][metric] for r in rows])
            ax.plot(x, med, "o-", ms=3, label=label)
            ax.fill_between(x, [r["q25"][metric] for r in rows], [r["q75"][metric] for r in rows],
                            alpha=0.2)
        ax.set_yscale("log")
        ax.set_xlabel(parameter)
        ax.set_title(LABELS[metric])
    axes[0].legend(fontsize=7)
    return _save(fig, path)


def study_figures(summary: list[dict[str, Any]], records: list[dict[str, Any]], spec: Any,
                  trajs: dict[str, Any], root: Path) -> list[Path]:
    """All figures of a comparison study: pole maps per subsystem, responses, sweep curves."""
    plt = _plt()
    paths = [responses(trajs, root / "responses.png")]
    for sub in spec.subsystems:
        name = sub.name
        if spec.sweep is not None:
            paths.append(sweep_curves(summary, spec.sweep.parameter,
                                      root / f"sweep-{name}.png", name))
            continue
        target = np.array(sub.poles, dtype=complex)
        poles: dict[str, list[complex]] = {}
        for rec in records:
            label = spec.columns[rec["unit"][0]].label
            pts = rec["subsystems"][name]["poles"]
            poles.setdefault(label, []).extend(complex(*p) for p in pts)
        fig, ax = plt.subplots(figsize=(6, 5))
        pole_map(ax, target, {k: np.array(v) for k, v in poles.items()},
                 f"{spec.title}: subsystem {name}")
        paths.append(_save(fig, root / f"poles-{name}.png"))
    return paths


def online_figures(runs: list[dict[str, Any]], root: Path) -> list[Path]:
    """Figs. 4.2-4.5 style, two figures per online run.

    ``online-<label>-response.png`` (Figs. 4.2 / 4.4): angles and angular rates (the tilt of
    the ideal-gain run dashed), the input and the gain entries ``F(k)`` against ``F0``.
    ``online-<label>-errors.png`` (Figs. 4.3 / 4.5): ``dA``, ``dB`` (2.18), ``dlambda`` (2.19)
    and ``rho(A + B F(k))`` (2.21) for the plant's linearization, ``||F(k) - F0||`` and
    ``||x(k)||`` (ideal-gain run dashed); held samples are ticked on the gain-error panel.

    Each run is a dict with ``label``, ``states``, ``t`` (K+1), ``x`` and ``x_ideal``
    (n x (K+1)), ``u`` (m x K), ``F`` (m x n x K, time last as in
    :class:`ddpp_opt.simulate.OnlineRun`), ``F0``, ``held_k`` and the per-step ``dA``, ``dB``,
    ``dlambda``, ``rho``, ``F_err``, ``x_norm`` (K) of :func:`ddpp_opt.metrics.tracking_errors`.
    """
    plt = _plt()
    paths = []
    for run in runs:
        slug = "-".join(w for w in _slug(run["label"]).split("-") if w)
        paths.append(_save(_online_response(plt, run), root / f"online-{slug}-response.png"))
        paths.append(_save(_online_errors(plt, run), root / f"online-{slug}-errors.png"))
    return paths


def _positive(values: Any) -> np.ndarray:
    """For log axes: values <= 0 and non-finite ones are not drawn."""
    v = np.asarray(values, float).copy()
    v[~(v > 0) | ~np.isfinite(v)] = np.nan
    return v


def _online_response(plt: Any, run: dict[str, Any]) -> Any:
    """Figs. 4.2 / 4.4: angles, rates, input and gain entries of one online run."""
    t = np.asarray(run["t"], float)
    tk = t[:-1]
    x, xi = np.asarray(run["x"], float), np.asarray(run["x_ideal"], float)
    names = list(run["states"])
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for i, s in enumerate(names):
        ax = axes[0, 1] if s.startswith("d") else axes[0, 0]
        ax.plot(t, x[i] if s.startswith("d") else np.rad2deg(x[i]), lw=0.8, label=names[i])
    if "theta_b" in names:
        j = names.index("theta_b")
        axes[0, 0].plot(t, np.rad2deg(xi[j]), "k--", lw=0.6, label="theta_b, ideal F0")
    axes[0, 0].set_ylabel("angle [deg]")
    axes[0, 1].set_ylabel("rate [rad/s]")
    u = np.atleast_2d(np.asarray(run["u"], float))
    for i in range(u.shape[0]):
        axes[1, 0].plot(tk, u[i], lw=0.6, label=f"u{i + 1}" if u.shape[0] > 1 else "u")
    axes[1, 0].set_ylabel("input u")
    F, F0 = np.asarray(run["F"], float), np.asarray(run["F0"], float)
    for i in range(F.shape[0]):
        for j in range(F.shape[1]):
            label = f"F[{names[j]}]" if F.shape[0] == 1 else f"F[{i + 1}, {names[j]}]"
            line = axes[1, 1].plot(tk, F[i, j], lw=0.8, label=label)[0]
            axes[1, 1].axhline(F0[i, j], color=line.get_color(), ls="--", lw=0.6)
    axes[1, 1].set_ylabel("gain F(k) (dashed: F0)")
    for ax in axes.ravel():
        ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{run['label']}: response")
    return fig


def _online_errors(plt: Any, run: dict[str, Any]) -> Any:
    """Figs. 4.3 / 4.5: identification, pole, gain and state errors of one online run."""
    t = np.asarray(run["t"], float)
    tk = t[:-1]
    xi = np.asarray(run["x_ideal"], float)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True)
    for key, label in (("dA", r"$\Delta A$"), ("dB", r"$\Delta B$")):
        axes[0, 0].semilogy(tk, _positive(run[key]), lw=0.8, label=label)
    axes[0, 0].set_title("identification errors (2.18)")
    axes[0, 1].semilogy(tk, _positive(run["dlambda"]), lw=0.8, label=r"$\delta\lambda$ (2.19)")
    axes[0, 1].semilogy(tk, _positive(run["rho"]), lw=0.8, label=r"$\rho(A + BF(k))$ (2.21)")
    axes[0, 1].axhline(1.0, color="k", lw=0.6)
    axes[0, 1].set_title("poles of the true linearization under F(k)")
    axes[1, 0].semilogy(tk, _positive(run["F_err"]), lw=0.8)
    held = np.asarray(run.get("held_k", []), int)
    if held.size:
        axes[1, 0].plot(tk[held], np.full(held.size, np.nanmin(_positive(run["F_err"]))),
                        "|", color="C3", ms=6, label="held")
        axes[1, 0].legend(fontsize=7)
    axes[1, 0].set_title(r"$\|F(k) - F_0\|$")
    axes[1, 1].semilogy(tk, _positive(run["x_norm"]), lw=0.8, label="online")
    axes[1, 1].semilogy(t, _positive(np.linalg.norm(xi, axis=0)), "k--", lw=0.6,
                        label="ideal F0")
    axes[1, 1].set_title(r"$\|x(k)\|$")
    for ax in (axes[0, 0], axes[0, 1], axes[1, 1]):
        ax.legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"{run['label']}: errors")
    return fig


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-")


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path
