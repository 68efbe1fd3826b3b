"""`python -m eval.bench_all`: the whole benchmark card in one run, within a time budget.

The command lives in the bench room, `eval.bench.bench_all` (its docstring lists the
parts); this module keeps the command's name.
"""

import sys

from eval.bench.bench_all import main

if __name__ == "__main__":
    sys.exit(main())
