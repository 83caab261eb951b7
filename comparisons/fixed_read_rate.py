"""The factor-graph tracker's error and speed against the read rate (issue 16, sparse reads).

``python -m comparisons.fixed_read_rate [--rates 120 40 12 6] [--seeds 1001 1002 1003 1004]``
simulates a museum visitor (``human`` path, 30 s) in a room drawn per seed, ideal (calibrated,
one channel, no multipath) and realistic (random offsets learnt from one reference tag, ETSI
hopping, two scatterers, a body blocking one pair for 1.5-4 s six times a minute), at each
read rate (read attempts per second while an antenna is active: four antennas share it, so 12
is 3 reads per antenna per second, about one read every third 25-50 ms dwell), tracks it from
the exact hyperbola solver's seeds and prints one markdown row per rate and condition: the
mean of the per-recording mean errors, the worst recording, the share of seconds with a
position, and the real-time factor of the tracker (recording length / tracking time, one
core, without reading the file). Seeds 1-20 were used for tuning; report on 1001 and up.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from fg_rfid.errors import EstimationError
from fg_rfid.fixed.factor_graph import ExactHyperbolaSolver
from fg_rfid.fixed.inputs import recording_geometry
from fg_rfid.fixed.track import track
from fg_rfid.recording import open_recording
from fg_rfid.sim.fixed import simulate_fixed

DURATION_S = 30.0
CONDITIONS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "realistic": {"random_offsets": True, "reference_tags": 1, "channel_plan": "etsi", "scatterers": 2,
                  "dropouts_per_min": 6.0, "dropout_scope": "pair", "dropout_length_s": (1.5, 4.0)},
}


def one_recording(rate_hz: float, seed: int, condition: str) -> dict[str, float] | None:
    """Mean error (m), share of seconds tracked and real-time factor of one recording; ``None``
    when the tracker never supported a track."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "walk.mcap"
        sim = simulate_fixed("human", seed, path, arrangement="random", read_rate_hz=rate_hz,
                             duration_s=DURATION_S, **CONDITIONS[condition])
        try:
            result = track(path, method="fg", model=ExactHyperbolaSolver(recording_geometry(open_recording(path))))
        except EstimationError:  # a failed track is a figure too
            return None
        t, xy = result.as_arrays()
        errors = np.linalg.norm(xy - sim.truth.position_at(t)[:, :2], axis=1)
        walk_ns = sim.truth.tracks[sim.truth.target_epc]["t_ns"]
        seconds = np.unique(np.floor((t - walk_ns[0]) * 1e-9)).size
        return {"mean_m": float(errors.mean()),
                "tracked": min(seconds / math.ceil((walk_ns[-1] - walk_ns[0]) * 1e-9), 1.0),
                "realtime": DURATION_S / result.runtime_s}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[120.0, 40.0, 12.0, 6.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1001, 1002, 1003, 1004])
    parser.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    args = parser.parse_args(argv)
    print("| reads/s | condition | tracked recordings | mean error m | worst m | seconds tracked | real time x |")
    print("|---|---|---|---|---|---|---|")
    for condition in args.conditions:
        for rate in args.rates:
            rows = [one_recording(rate, seed, condition) for seed in args.seeds]
            ok = [r for r in rows if r is not None]
            if not ok:
                print(f"| {rate:g} | {condition} | 0/{len(rows)} | - | - | - | - |", flush=True)
                continue
            print(f"| {rate:g} | {condition} | {len(ok)}/{len(rows)} | {np.mean([r['mean_m'] for r in ok]):.3f} | "
                  f"{max(r['mean_m'] for r in ok):.3f} | {np.mean([r['tracked'] for r in ok]):.2f} | "
                  f"{np.median([r['realtime'] for r in ok]):.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
