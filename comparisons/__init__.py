"""Monte Carlo comparisons of every method, Cramer-Rao bounds, tables and plots.

A folder of the repository, not an installed package: run its modules from the repository's
root (``python -m comparisons.handheld_fg``). They write under the current directory, into
:data:`RESULTS_DIR`, or where ``--out`` says.
"""

from pathlib import Path

#: Default output of the comparisons, relative to the current directory.
RESULTS_DIR = Path("comparisons") / "results"

#: Seeds the estimators' shipped settings were chosen on (simulated recordings and walks), and
#: the first of the report seeds, on which every results README's figures are measured: a
#: figure on a seed a setting was chosen by looking at would flatter the estimator.
TUNING_SEEDS = (1, 20)
REPORT_SEEDS_FROM = 1001


def seed_kind(seeds) -> str:
    """Which seeds these are: ``report`` seeds, ``tuning`` seeds, or a ``mixed`` set."""
    seeds = list(seeds)
    if all(s >= REPORT_SEEDS_FROM for s in seeds):
        return "report"
    if all(TUNING_SEEDS[0] <= s <= TUNING_SEEDS[1] for s in seeds):
        return "tuning"
    return "mixed"


def seeds_note(seeds) -> str:
    """The sentence every results README carries: which seeds ran, and which the settings were tuned on."""
    seeds = sorted(set(seeds))
    span = f"{seeds[0]}-{seeds[-1]}" if len(seeds) > 1 and seeds[-1] - seeds[0] == len(seeds) - 1 else ", ".join(map(str, seeds))
    kind = seed_kind(seeds)
    tuned = f"the estimators' settings were tuned on seeds {TUNING_SEEDS[0]}-{TUNING_SEEDS[1]}"
    if kind == "report":
        return f"Seeds {span} (report seeds: {tuned}, none of these)."
    if kind == "tuning":
        return f"Seeds {span} (tuning seeds: {tuned}, so these figures are in-sample)."
    return f"Seeds {span} (a mix: {tuned}; the seeds from {REPORT_SEEDS_FROM} on are held out)."
