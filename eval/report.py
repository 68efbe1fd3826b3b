"""`python -m eval.report` (`--check`): regenerates the results tables of the docs.

The command lives in the reports room, `eval.reports.report` (its docstring describes the
generated blocks); this module keeps the command's name.
"""

import sys

from eval.reports.report import main

if __name__ == "__main__":
    sys.exit(main())
