"""Reports of a battery run: per-cell medians, verdict hit rates, the ``auto`` ratios, their
Markdown tables and the tidy CSV (see :mod:`ddpp_opt.battery`)."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..result import Status

if TYPE_CHECKING:
    from .spec import BatterySpec

__all__ = ["json_safe", "markdown", "summarize", "write_rows"]


def _median(values: list[float]) -> float:
    return float(np.median(values)) if values else math.nan


def _verdict(rows: list[dict[str, Any]]) -> dict[str, Any]:
    bad = [r for r in rows if r["bad"]]
    good = [r for r in rows if r["good"]]
    bad_flag = sum(r["status"] != Status.OPTIMAL for r in bad)
    good_flag = sum(r["status"] != Status.OPTIMAL for r in good)
    return {"placements": len(rows), "bad": len(bad), "bad_flagged": bad_flag,
            "bad_optimal": len(bad) - bad_flag,
            "hit_rate": bad_flag / len(bad) if bad else math.nan,
            "good": len(good), "good_flagged": good_flag,
            "false_alarm_rate": good_flag / len(good) if good else math.nan}


BLOCK = 5
"""With at least two blocks of this many seeds, :func:`summarize` also counts the ``auto``
criteria per block of seeds (issue 11 measured with five seeds per cell: the per-cell
"best of four" is then the luckiest of four noisy medians, docs/real-plants.md session 15),
and the same count for the per-cell best method in hindsight (session 16)."""


def summarize(rows: list[dict[str, Any]], spec: BatterySpec | None = None,
              blocks: bool = True) -> dict[str, Any]:
    """Per-cell medians, verdict hit rates and the ``auto`` ratios.

    Parameters
    ----------
    rows : list of dict
        The output of :func:`run_battery`.
    spec : BatterySpec, optional
        Gives ``verdict_labels``, ``auto_label``, ``compare_labels`` and ``eiv_label``
        (default: ls/tls, "auto", ls/tls/two-step/iv, "eiv-true").

    Returns
    -------
    dict
        ``cells``: list of {plant, condition, method, n, median_pole_error, bad, good,
        optimal, bad_optimal}; ``verdict``: {labels, placements, bad, bad_flagged,
        bad_optimal, hit_rate (target >= 0.95), good, good_flagged, false_alarm_rate (target
        <= 0.10)} over the verdict labels, with the same per condition (``by_condition``) and
        per plant (``by_plant``);
        ``auto``: per (plant, condition) ratios of the auto median to the best compare median
        and to the eiv median, with counts (None when the rows hold no auto label), and with
        ``blocks`` and at least ``2 BLOCK`` seeds, ``blocks``: per block of :data:`BLOCK`
        consecutive seeds, ``{seeds: [first, last], above_1.25_best, oracle_above_1.25_best,
        worse_2x_eiv}``; the oracle is, per cell, the label (of the compare labels and auto)
        with the smallest median over all seeds, the best fixed choice in hindsight: its
        count says how many of auto's block misses any choice of method would have.
    """
    vlabels = spec.verdict_labels if spec else ("ls", "tls")
    alabel = spec.auto_label if spec else "auto"
    clabels = spec.compare_labels if spec else ("ls", "tls", "two-step", "iv")
    elabel = spec.eiv_label if spec else "eiv-true"
    groups: dict[tuple[str, str, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["plant"], r["condition"], r["method"]), []).append(r)
    cells = []
    med: dict[tuple[str, str, str], float] = {}
    for (pl, cd, me), rs in groups.items():
        opt = [r["status"] == Status.OPTIMAL for r in rs]
        med[(pl, cd, me)] = m_ = _median([r["pole_error"] for r in rs])
        cells.append({"plant": pl, "condition": cd, "method": me, "n": len(rs),
                      "median_pole_error": m_, "bad": sum(r["bad"] for r in rs),
                      "good": sum(r["good"] for r in rs), "optimal": sum(opt),
                      "bad_optimal": sum(r["bad"] and o for r, o in zip(rs, opt))})
    vr = [r for r in rows if r["method"] in vlabels]
    verdict = _verdict(vr)
    verdict["labels"] = list(vlabels)
    verdict["by_condition"] = {cd: _verdict([r for r in vr if r["condition"] == cd])
                               for cd in dict.fromkeys(r["condition"] for r in vr)}
    verdict["by_plant"] = {pl: _verdict([r for r in vr if r["plant"] == pl])
                           for pl in dict.fromkeys(r["plant"] for r in vr)}
    auto = None
    if alabel and any(r["method"] == alabel for r in rows):
        per = []
        for pl, cd in dict.fromkeys((r["plant"], r["condition"]) for r in rows):
            a = med.get((pl, cd, alabel), math.nan)
            best = min((med[(pl, cd, c)] for c in clabels if (pl, cd, c) in med),
                       default=math.nan)
            e = med.get((pl, cd, elabel), math.nan) if elabel else math.nan
            per.append({"plant": pl, "condition": cd, "auto": a, "best": best, "eiv": e,
                        "ratio_best": _ratio(a, best), "ratio_eiv": _ratio(a, e)})
        auto = {"label": alabel, "cells": per,
                "within_1.25_best": sum(c["ratio_best"] <= 1.25 for c in per),
                "worse_2x_eiv": sum(c["ratio_eiv"] > 2 for c in per), "n_cells": len(per)}
        seeds = sorted({r["seed"] for r in rows})
        if blocks and len(seeds) >= 2 * BLOCK:
            oracle = _best_in_hindsight(per, (*clabels, alabel), med)
            per_block: list[dict[str, Any]] = []
            for b in range(len(seeds) // BLOCK):
                some = set(seeds[b * BLOCK: (b + 1) * BLOCK])
                sub = summarize([r for r in rows if r["seed"] in some], spec, False)
                a = sub["auto"]
                bmed = {(c["plant"], c["condition"], c["method"]): c["median_pole_error"]
                        for c in sub["cells"]}
                per_block.append({"seeds": [min(some), max(some)],
                                  "above_1.25_best": a["n_cells"] - a["within_1.25_best"],
                                  "oracle_above_1.25_best": sum(_ratio(bmed[(
                                      c["plant"], c["condition"],
                                      oracle[(c["plant"], c["condition"])])], c["best"]) > 1.25
                                      for c in a["cells"]),
                                  "worse_2x_eiv": a["worse_2x_eiv"]})
            auto["blocks"] = per_block
    return {"cells": cells, "verdict": verdict, "auto": auto}


def _best_in_hindsight(cells: list[dict[str, Any]], labels: tuple[str, ...],
                       med: dict[tuple[str, str, str], float]) -> dict[tuple[str, str], str]:
    """Per (plant, condition) the label with the smallest median over all the seeds: the best
    fixed choice in hindsight, which :func:`summarize` judges per block of seeds like auto."""
    out = {}
    for c in cells:
        key = (c["plant"], c["condition"])
        have = [m for m in labels if (*key, m) in med]
        out[key] = min(have, key=lambda m: med[(*key, m)])  # noqa: B023  (used at once)
    return out


EXACT = 1e-9
"""Pole errors at or below this are exact (rounding level): two of them compare as equal."""


def _ratio(a: float, b: float) -> float:
    """``a / b`` of two median pole errors; 1 when both are exact (:data:`EXACT`: noiseless
    cells, where 4.9e-14 against 1.9e-14 is rounding, not a worse method)."""
    if a <= EXACT and b <= EXACT:
        return 1.0
    return a / b if b > 0 else (1.0 if a == b else math.inf)


def _fmt(x: float) -> str:
    return "nan" if x != x else ("inf" if math.isinf(x) else f"{x:.3g}")


def markdown(summary: dict[str, Any]) -> str:
    """Markdown tables of a :func:`summarize` result."""
    cells = summary["cells"]
    methods = list(dict.fromkeys(c["method"] for c in cells))
    keys = list(dict.fromkeys((c["plant"], c["condition"]) for c in cells))
    by = {(c["plant"], c["condition"], c["method"]): c for c in cells}
    out = ["### Median true pole error (bad / n, bad-but-optimal in brackets)", "",
           "| plant | condition | " + " | ".join(methods) + " |",
           "|---|---|" + "---|" * len(methods)]
    for pl, cd in keys:
        vals = []
        for me in methods:
            c = by.get((pl, cd, me))
            vals.append("" if c is None else f"{_fmt(c['median_pole_error'])} "
                        f"({c['bad']}/{c['n']} [{c['bad_optimal']}])")
        out.append(f"| {pl} | {cd} | " + " | ".join(vals) + " |")
    v = summary["verdict"]
    out += ["", f"### Verdict over {', '.join(v['labels'])} ({v['placements']} placements)"]
    for key, head in (("by_condition", "condition"), ("by_plant", "plant")):
        out += ["", f"| {head} | placements | bad | bad flagged | bad but optimal | hit rate "
                "(>= 95%) | good | good flagged | false alarms (<= 10%) |",
                "|---|---|---|---|---|---|---|---|---|"]
        for name, w in [*v.get(key, {}).items(), ("**all**", v)]:
            out.append(f"| {name} | {w['placements']} | {w['bad']} | {w['bad_flagged']} | "
                       f"{w['bad_optimal']} | {_fmt(w['hit_rate'])} | {w['good']} | "
                       f"{w['good_flagged']} | {_fmt(w['false_alarm_rate'])} |")
    per_method: dict[str, list[int]] = {}
    for c in cells:
        t = per_method.setdefault(c["method"], [0, 0, 0, 0])
        t[0] += c["n"]
        t[1] += c["bad"]
        t[2] += c["bad_optimal"]
        t[3] += c["good"]
    out += ["", "### Per method", "", "| method | placements | bad | bad but optimal | good |",
            "|---|---|---|---|---|"]
    out += [f"| {me} | {t[0]} | {t[1]} | {t[2]} | {t[3]} |" for me, t in per_method.items()]
    a = summary.get("auto")
    if a:
        out += ["", f"### `{a['label']}` against the best of the compare labels and eiv", "",
                "| plant | condition | auto | best | ratio | eiv | ratio |",
                "|---|---|---|---|---|---|---|"]
        out += [f"| {c['plant']} | {c['condition']} | {_fmt(c['auto'])} | {_fmt(c['best'])} | "
                f"{_fmt(c['ratio_best'])} | {_fmt(c['eiv'])} | {_fmt(c['ratio_eiv'])} |"
                for c in a["cells"]]
        out += ["", f"within 1.25x best: {a['within_1.25_best']} of {a['n_cells']} cells; "
                f"worse than 2x eiv: {a['worse_2x_eiv']} (target <= 2)"]
        if a.get("blocks"):
            bl = a["blocks"]
            out += ["", f"per block of {BLOCK} seeds ("
                    + ", ".join(f"{b['seeds'][0]}-{b['seeds'][1]}" for b in bl)
                    + "): cells above 1.25x best "
                    + ", ".join(str(b["above_1.25_best"]) for b in bl)
                    + " (the per-cell best method of all seeds: "
                    + ", ".join(str(b["oracle_above_1.25_best"]) for b in bl)
                    + "); worse than 2x eiv " + ", ".join(str(b["worse_2x_eiv"]) for b in bl)]
    return "\n".join(out) + "\n"


def json_safe(x: Any) -> Any:
    """``x`` with non-finite floats as JSON can hold them (NaN as null, inf as "inf") and numpy
    bools as bools, recursively through dicts and lists."""
    if isinstance(x, float) and not math.isfinite(x):
        return None if x != x else ("inf" if x > 0 else "-inf")
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [json_safe(v) for v in x]
    if isinstance(x, (np.bool_,)):
        return bool(x)
    return x


def write_rows(rows: list[dict[str, Any]], path: str | Path) -> Path:
    """Write the rows as a tidy CSV."""
    path = Path(path)
    cols = ["plant", "condition", "seed", "method", "status", "pole_error", "rho", "bad", "good",
            "cond_T", "seconds", "message", "warnings"]
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    return path

