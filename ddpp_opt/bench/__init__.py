"""Solver benchmarks: the structured paths against the dense Kronecker system (issue 7).

Everything is measured side by side in one run (this machine is small and noisy: ratios, not
absolute times, are the result). ``ddpp bench`` and ``benchmarks/bench_structured.py`` call
:func:`run` (:mod:`.scaling`), :func:`grid` (:mod:`.formulation_grid`) and :func:`overhead`;
``benchmarks/bench_front.py`` calls :func:`front_door` (``place()`` against its kernel and the
dense lstsq, issue 13), :func:`verdict_cost` (the verdict against the solve, issue 11) and
:func:`eiv_sweep` (eiv against N, both backends), once per BLAS thread setting
(:mod:`.per_call`).
"""

from __future__ import annotations

from .formulation_grid import GRID_BUDGET as GRID_BUDGET
from .formulation_grid import GridCase as GridCase
from .formulation_grid import grid as grid
from .formulation_grid import grid_markdown as grid_markdown
from .formulation_grid import grid_plot as grid_plot
from .formulation_grid import grid_slopes as grid_slopes
from .per_call import OVERHEAD_CASES as OVERHEAD_CASES
from .per_call import eiv_markdown as eiv_markdown
from .per_call import eiv_sweep as eiv_sweep
from .per_call import front_door as front_door
from .per_call import front_door_markdown as front_door_markdown
from .per_call import overhead as overhead
from .per_call import overhead_markdown as overhead_markdown
from .per_call import verdict_cost as verdict_cost
from .per_call import verdict_markdown as verdict_markdown
from .scaling import WARMUP as WARMUP
from .scaling import Case as Case
from .scaling import acceptance as acceptance
from .scaling import blas_threads as blas_threads
from .scaling import closed_loop_data as closed_loop_data
from .scaling import markdown as markdown
from .scaling import plot as plot
from .scaling import random_data as random_data
from .scaling import run as run
from .scaling import slopes as slopes

__all__ = ["Case", "GridCase", "run", "grid", "grid_markdown", "grid_plot", "grid_slopes",
           "acceptance", "markdown", "slopes", "plot", "random_data", "blas_threads",
           "closed_loop_data", "front_door", "front_door_markdown", "eiv_sweep", "eiv_markdown",
           "overhead", "overhead_markdown", "WARMUP", "GRID_BUDGET", "OVERHEAD_CASES"]
