"""The factor-graph tracker on every visitor of a ``simulate museum`` recording (issue 16).

``python -m tests.fixed.museum_figures FILE [FILE ...]`` tracks every EPC of each recording
except the setup's reference tags, one :class:`FactorGraphTracker` per tag (exact hyperbola
seeds), and prints per recording: tags tracked, the mean and worst of the per-tag mean errors
against ``/truth/tag_position`` (per EPC), the tags' reads per second and the median real-time
factor of one tag's tracker on one core. E.g. ``fg-rfid simulate museum --visitors 12
--readers 1 --seed 1001 --duration 30 --channel-plan fixed --dropouts-per-min 0 --out a.mcap``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fg_rfid.fixed.factor_graph import FactorGraphTracker
from fg_rfid.recording import open_recording


def recording_figures(path: str) -> str:
    """One markdown row of a recording's per-tag figures."""
    rec = open_recording(path)
    reads, truth = rec.reads(), rec.truth_tag_positions()
    read_epc, truth_epc = np.char.lower(reads.epc.astype(str)), np.char.lower(truth.epc.astype(str))
    references = {str(r["epc"]).lower() for r in rec.setup.reference_tags or []}
    duration_s = (int(reads.t_ns[-1]) - int(reads.t_ns[0])) * 1e-9
    means, rates, realtime = [], [], []
    epcs = sorted(set(read_epc.tolist()) - references)
    for epc in epcs:
        tic = time.perf_counter()
        tracker = FactorGraphTracker(rec.setup, epc)
        tracker.push(reads)
        tracker.flush()
        realtime.append(duration_s / (time.perf_counter() - tic))
        rates.append(np.count_nonzero(read_epc == epc) / duration_s)
        points = tracker.smoothed()
        if not points:
            continue
        mine = truth_epc == epc
        t = np.array([p.t_ns for p in points])
        dx = np.array([p.x for p in points]) - np.interp(t, truth.t_ns[mine], truth.x[mine])
        dy = np.array([p.y for p in points]) - np.interp(t, truth.t_ns[mine], truth.y[mine])
        means.append(float(np.mean(np.hypot(dx, dy))))
    mean = f"{np.mean(means):.3f} | {max(means):.3f}" if means else "- | -"
    return (f"| {path} | {len(means)}/{len(epcs)} | {mean} | {np.mean(rates):.1f} | "
            f"{np.median(realtime):.1f} |")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+")
    args = parser.parse_args(argv)
    print("| recording | tags tracked | mean of tag means m | worst tag m | reads/s per tag | real time x per tag |")
    print("|---|---|---|---|---|---|")
    for path in args.recordings:
        print(recording_figures(path), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
