"""Monte Carlo comparisons of every method, Cramer-Rao bounds, tables and plots.

A folder of the repository, not an installed package: run its modules from the repository's
root (``python -m comparisons.handheld_fg``). They write under the current directory, into
:data:`RESULTS_DIR`, or where ``--out`` says.
"""

from pathlib import Path

#: Default output of the comparisons, relative to the current directory.
RESULTS_DIR = Path("comparisons") / "results"
