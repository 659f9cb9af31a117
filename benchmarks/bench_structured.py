"""Structured LS / TLS against the dense Kronecker system (issue 7); prints Markdown tables.

Run:  python benchmarks/bench_structured.py [--quick] [--out DIR]
      OPENBLAS_NUM_THREADS=1 python benchmarks/bench_structured.py   (and =2: record both)
Same as ``ddpp bench``.
"""

from __future__ import annotations

import sys

from ddpp_opt.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
