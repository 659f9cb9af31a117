"""Reports of a study run: summaries, the Markdown table and the output files.

Works on a finished :class:`~ddpp_opt.study.StudyResult` and knows nothing of how its units
were run (:mod:`ddpp_opt.study`) or drawn (:mod:`ddpp_opt.plots`).
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .result import Status
from .study_spec import STUDY_METRICS

if TYPE_CHECKING:
    from .study import StudyResult

__all__ = ["markdown_table", "summarize", "write_atomic", "write_outputs"]


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (readers never see a
    partial file; parents are created)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def summarize(result: StudyResult) -> list[dict[str, Any]]:
    """Median and quartiles per column x sweep value x subsystem and metric.

    Parameters
    ----------
    result : StudyResult

    Returns
    -------
    list of dict
        ``{"label", "subsystem", "sweep", "median", "q25", "q75", "printed", "failed",
        "suspect"}`` in spec order; ``failed`` counts placements without a gain (status
        neither ok nor suspect), ``suspect`` those the independent verdict flagged
        (``Status.SUSPECT``: the metrics still use their gain and model).
    """
    groups: dict[tuple[int, int | None, str], list[dict[str, Any]]] = {}
    for rec in result.records:
        c, s, _ = rec["unit"]
        for sub, res in rec["subsystems"].items():
            groups.setdefault((c, s, sub), []).append(res)
    out = []
    for (c, s, sub), runs in groups.items():
        col = result.spec.columns[c]
        stats: dict[str, dict[str, float]] = {"median": {}, "q25": {}, "q75": {}}
        for metric in STUDY_METRICS:
            vals = np.array([r["metrics"].get(metric, np.nan) for r in runs], float)
            if np.isnan(vals).all():
                continue
            q25, med, q75 = np.percentile(vals, [25, 50, 75])
            stats["median"][metric], stats["q25"][metric], stats["q75"][metric] = med, q25, q75
        out.append({"label": col.label, "subsystem": sub, "sweep": result.spec.sweep_value(s),
                    **stats, "printed": col.printed.get(sub, {}),
                    "failed": sum(_failed(r["status"]) for r in runs),
                    "suspect": sum(_status(r["status"]) is Status.SUSPECT for r in runs)})
    return out


def _status(value: str) -> Status | None:
    """The :class:`~ddpp_opt.result.Status` of a record's status string (records, also cached
    ones, store its value); None for a string that is no status."""
    try:
        return Status(value)
    except ValueError:
        return None


def _failed(value: str) -> bool:
    """A placement without a gain: a status neither ok nor suspect (or no status at all)."""
    st = _status(value)
    return st is None or not (st.ok or st is Status.SUSPECT)


def _cell(row: dict[str, Any], metric: str) -> str:
    if metric not in row["median"]:
        return "-"
    cell = f"{row['median'][metric]:.4g} [{row['q25'][metric]:.3g}, {row['q75'][metric]:.3g}]"
    if metric in row["printed"]:
        cell += f" *{row['printed'][metric]:g}*"
    return cell


def markdown_table(result: StudyResult) -> str:
    """Medians with interquartile ranges, the printed values alongside where given.

    Parameters
    ----------
    result : StudyResult

    Returns
    -------
    str
        A Markdown section: title, a note and one table row per column x subsystem (x sweep
        value).
    """
    summary = summarize(result)
    lines = [f"## {result.spec.title}", "",
             f"Medians over {result.seeds} seeds [25%, 75%]; printed values in *italics*.", ""]
    sweep = result.spec.sweep is not None
    shown = [k for k in STUDY_METRICS if any(k in r["median"] for r in summary)]
    head = ["column", "subsystem"] + (["sweep"] if sweep else []) + shown
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in summary:
        cells = [row["label"], row["subsystem"]] + ([str(row["sweep"])] if sweep else [])
        cells += [_cell(row, metric) for metric in shown]
        if row["failed"]:
            cells[0] += f" ({row['failed']} failed)"
        if row["suspect"]:
            cells[0] += f" ({row['suspect']} suspect)"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_outputs(result: StudyResult, out: str | Path, figures: bool = True) -> list[Path]:
    """Write ``results.csv`` (tidy), ``table.md`` and the PNG figures into ``out``.

    Parameters
    ----------
    result : StudyResult
    out : path
        Output folder (created).
    figures : bool
        Also draw the figures (:func:`ddpp_opt.plots.study_figures`).

    Returns
    -------
    list of Path
        The files written.
    """
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=["seed", "column", "sweep", "subsystem", "metric",
                                             "value", "status"])
    writer.writeheader()
    writer.writerows(result.rows())
    write_atomic(root / "results.csv", buf.getvalue())
    write_atomic(root / "table.md", markdown_table(result))
    paths = [root / "results.csv", root / "table.md"]
    if figures:
        from . import plots
        from .study import simulate_experiment

        spec = result.spec
        responses: dict[str, Any] = {}
        for c, col in enumerate(spec.columns):  # seed 0 of every distinct experiment
            exp, _ = spec.setup(c, None)
            name = (col.excitation or exp.excitation).kind + (
                " + noise" if exp.noise_std else "")
            responses.setdefault(name, simulate_experiment(spec.plant, exp, 0))
        paths += plots.study_figures(summarize(result), result.records, spec, responses, root)
    return paths
