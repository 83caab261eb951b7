"""Museum scale (issue 16): every visitor's tag tracked at once, on this machine and projected.

Recordings come from ``fg-rfid simulate museum`` (docs/contract.md section 4), in the two
conditions its docstring names (``fg_rfid.sim.museum``):

- ideal: ``--channel-plan fixed --scatterers 0`` and no reference tag;
- realistic: ``--channel-plan etsi --scatterers 2 --random-offsets`` and a reference tag on
  every doorway's lintel (``--reference-tags`` one less than the readers, one for one reader):
  each reader's antennas have offsets of their own, and a reader that reads no reference tag
  cannot be calibrated (an installation puts one in every reader's field);

bodies block in both. Each is tracked by ``track_all_tags`` (what ``fg-rfid track FILE
--all-tags`` runs), with the factor graph, and scored against ``/truth/tag_position`` per EPC.

- **Speed**: tags x real time per core (tags times the recording's length, over the run's
  time times its workers) for 10, 50 and 200 visitors, ``local`` against ``ray``, 1 and 2
  workers. The readers grow with the visitors (1, 4, 16: about 12 visitors a reader, the
  density of the first acceptance row), so each tag is read about as often in every row
  and the rows measure scale, not read rate. The driver's own rate (decoding, splitting by
  EPC, routing; the part that does not spread over workers) is measured alone.
- **Memory per live tag**: the resident memory a process gains per live tracker, in a fresh
  process tracking the 50-visitor recording in-process (``engine='inline'``).
- **Accuracy per tag** against the number of visitors (10, 50, 200 in one reader's field:
  the Gen2 inventory shares the reader's rate among them) and the number of readers (1, 2,
  3, with 12 visitors a reader): each visitor's mean error, the mean over visitors, the
  worst visitor, and the coverage of the 1-sigma bounds (the fraction of positions whose x
  and y errors are within their sigmas; 68 % for honest Gaussian bounds).
- **The issue's acceptance rows**: 12 visitors in one reader's field, ideal and realistic
  (mean error per recording, every tag tracked, no reference tag in the output); 50 visitors
  for 10 minutes, realistic, 4 readers, 2 workers: real-time factor, every visitor's mean
  error where two antenna pairs read the tag (both antennas of two pairs within 0.5 s of the
  position), and ``local`` against ``ray`` tracks.
- **A projection** of the Ray cluster a site of 5,000 tags needs, written out with its
  arithmetic, from the measured cost per tag, memory per tag and the driver's rate.

Seeds: the recordings use report seeds 1001 and up; the tracker's settings were tuned on
seeds 1-20 by its own comparisons. Outputs in ``--out`` (default
``comparisons/results/museum``, ``museum-quick`` with ``--quick``): ``README.md`` (the tables,
the machine, the command), ``results.json``.

Run: ``python -m comparisons.museum [--quick] [--out DIR]`` (``--quick``: shorter recordings,
fewer sizes, for a check of the machinery, not for the figures).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from comparisons import RESULTS_DIR
from comparisons.bench import json_default, machine_info
from comparisons.report import markdown_table

REPORT_SEED = 1001
CONDITIONS = {
    "ideal": ["--channel-plan", "fixed", "--scatterers", "0"],
    "realistic": ["--channel-plan", "etsi", "--scatterers", "2", "--random-offsets"],
}

#: Visitors a reader watches in the speed rows and the readers sweep (the first acceptance row's density).
VISITORS_PER_READER = 12.5
#: A position counts as "read by two pairs" when both antennas of two pairs read its tag this close in time.
TWO_PAIRS_WINDOW_S = 0.5
#: The issue's acceptance figures.
GOALS = {"ideal_mean_error_m": 0.10, "realistic_mean_error_m": 0.35, "real_time_factor": 2.0,
         "visitor_two_pair_error_m": 0.35}
#: The memory probe's warm-up: enough reads for a first tracker to load and compile everything.
WARM_UP_S = 3.0
#: The projected site, and the node the projection counts in.
SITE_TAGS = 5000
NODE_CORES = 32
#: Real time the projected cluster must keep up with, as the acceptance row asks of this machine.
SITE_REAL_TIME_FACTOR = 2.0


@dataclass(frozen=True)
class Scene:
    """One simulated recording: who, where, how long, in which conditions."""

    visitors: int
    readers: int
    duration_s: float
    conditions: str
    seed: int = REPORT_SEED

    @property
    def name(self) -> str:
        return f"museum-v{self.visitors}-r{self.readers}-{self.duration_s:g}s-{self.conditions}-seed{self.seed}"


def reference_tags(scene: Scene) -> int:
    """The reference tags of a scene: none in ideal conditions (calibrated antennas), else one on
    every doorway's lintel (read by the readers on both sides; one on an end wall for one reader)."""
    return 0 if scene.conditions == "ideal" else max(1, scene.readers - 1)


@dataclass(frozen=True)
class Plan:
    """What a run measures: the scenes of each experiment."""

    speed: tuple[tuple[Scene, tuple[tuple[str, int], ...]], ...]
    visitors: tuple[Scene, ...]
    readers: tuple[Scene, ...]
    twelve: tuple[Scene, ...]
    fifty: Scene
    memory: Scene
    memory_s: float


def _readers_for(visitors: int) -> int:
    return max(1, math.ceil(visitors / VISITORS_PER_READER))


def plan(quick: bool) -> Plan:
    """The full plan, or the quick one (short recordings, two sizes)."""
    every = (("local", 1), ("local", 2), ("ray", 1), ("ray", 2))
    if quick:
        speed = ((Scene(10, 1, 10.0, "realistic"), every), (Scene(50, 4, 8.0, "realistic"), every[1::2]))
        return Plan(speed=speed,
                    visitors=(Scene(10, 1, 10.0, "realistic"), Scene(50, 1, 10.0, "realistic")),
                    readers=(Scene(12, 1, 8.0, "realistic"), Scene(24, 2, 8.0, "realistic")),
                    twelve=(Scene(12, 1, 12.0, "ideal"), Scene(12, 1, 12.0, "realistic")),
                    fifty=Scene(50, 4, 12.0, "realistic"), memory=Scene(50, 4, 12.0, "realistic"), memory_s=10.0)
    speed = tuple((Scene(v, _readers_for(v), d, "realistic"), every) for v, d in ((10, 120.0), (50, 120.0), (200, 60.0)))
    twelve = tuple(Scene(12, 1, 120.0, c, REPORT_SEED + i) for c in ("ideal", "realistic") for i in range(3))
    return Plan(speed=speed,
                visitors=tuple(Scene(v, 1, 60.0, "realistic") for v in (10, 50, 200)),
                readers=tuple(Scene(12 * r, r, 60.0, "realistic") for r in (1, 2, 3)),
                twelve=twelve, fifty=Scene(50, 4, 600.0, "realistic"), memory=Scene(50, 4, 600.0, "realistic"),
                memory_s=120.0)


def _cli() -> list[str]:
    """The ``fg-rfid`` command of this interpreter's environment."""
    return [sys.executable, "-m", "fg_rfid"]


class Recordings:
    """The scenes' recordings, simulated once each into ``folder``."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.simulation_s: dict[str, float] = {}

    def path(self, scene: Scene) -> Path:
        out = self.folder / f"{scene.name}.mcap"
        if not out.exists():
            argv = _cli() + ["simulate", "museum", "--visitors", str(scene.visitors), "--seed", str(scene.seed),
                             "--out", str(out), "--duration", f"{scene.duration_s:g}", "--readers", str(scene.readers),
                             *CONDITIONS[scene.conditions], "--reference-tags", str(reference_tags(scene)), "--quiet"]
            tic = time.perf_counter()
            done = subprocess.run(argv, capture_output=True, text=True, check=False)
            if done.returncode != 0:
                raise RuntimeError(f"{' '.join(argv)} failed: {done.stderr.strip()[-400:]}")
            self.simulation_s[scene.name] = time.perf_counter() - tic
            _say(f"  simulated {scene.name} in {self.simulation_s[scene.name]:.1f} s")
        return out


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


# -- running and scoring ------------------------------------------------------------------


def track(path: Path, engine: str, workers: int) -> Any:
    """``track --all-tags`` on ``path`` (the factor graph)."""
    from fg_rfid.fixed.all_tags import track_all_tags

    return track_all_tags(path, "fg", engine=engine, workers=workers)


def _pair_coverage(reads: Any, epc: str, pairs: list[tuple[int, int]], times: np.ndarray) -> np.ndarray:
    """How many antenna pairs read ``epc`` on both antennas within ``TWO_PAIRS_WINDOW_S`` of each time."""
    mine = reads.select(np.char.lower(reads.epc.astype(str)) == epc.lower())
    window = int(TWO_PAIRS_WINDOW_S * 1e9)
    count = np.zeros(times.size, dtype=int)
    for a, b in pairs:
        both = np.ones(times.size, dtype=bool)
        for port in (a, b):
            t = np.sort(mine.t_ns[mine.antenna == port])
            near = np.searchsorted(t, times + window, "right") - np.searchsorted(t, times - window, "left")
            both &= near > 0
        count += both
    return count


def score(path: Path, result: Any) -> dict[str, Any]:
    """Every visitor's errors against the truth, and the recording's summary."""
    from fg_rfid.recording import open_recording

    rec = open_recording(path)
    setup = rec.setup
    references = {str(t["epc"]).lower() for t in setup.reference_tags or []}
    truth = rec.truth_tag_positions()
    reads = rec.reads()
    truth_epcs = np.char.lower(truth.epc.astype(str))
    visitors = sorted({str(e) for e in truth.epc if str(e).lower() not in references})
    pairs = [tuple(p) for p in setup.antenna_pairs]
    by_epc: dict[str, list[Any]] = {}
    for t in result.tracks:
        by_epc.setdefault(t.epc.lower(), []).append(t)
    rows = []
    all_errors, covered, sigmas = [], 0, 0
    for epc in visitors:
        tracks = by_epc.get(epc.lower(), [])
        points = [p for t in tracks for p in t.positions]
        row: dict[str, Any] = {"epc": epc, "tracks": len(tracks), "positions": len(points),
                               "reads": int(sum(t.reads for t in tracks)), "tracked": bool(points)}
        if points:
            mine = truth.select(truth_epcs == epc.lower())
            times = np.array([p.t_ns for p in points], dtype=np.int64)
            inside = (times >= mine.t_ns[0]) & (times <= mine.t_ns[-1])
            xy = np.array([[p.x, p.y] for p in points])[inside]
            at = times[inside].astype(float)
            true = np.stack([np.interp(at, mine.t_ns, mine.x), np.interp(at, mine.t_ns, mine.y)], axis=1)
            error = np.linalg.norm(xy - true, axis=1)
            sig = np.array([[np.nan if p.sigma_x is None else p.sigma_x, np.nan if p.sigma_y is None else p.sigma_y]
                            for p in points])[inside]
            within = np.abs(xy - true) <= sig
            covered += int(np.count_nonzero(within))
            sigmas += int(np.count_nonzero(np.isfinite(sig)))
            two = _pair_coverage(reads, epc, pairs, times[inside]) >= 2
            row.update(mean_error_m=float(np.mean(error)), two_pair_positions=int(np.count_nonzero(two)),
                       two_pair_mean_error_m=float(np.mean(error[two])) if np.any(two) else None,
                       coverage_1sigma=float(np.mean(within[np.isfinite(sig)])) if np.isfinite(sig).any() else None)
            all_errors.append(error)
        rows.append(row)
    errors = np.concatenate(all_errors) if all_errors else np.array([])
    means = [r["mean_error_m"] for r in rows if r["tracked"]]
    two_pair = [r["two_pair_mean_error_m"] for r in rows if r.get("two_pair_mean_error_m") is not None]
    duration = result.duration_s
    return {
        "recording": path.name, "visitors": len(visitors), "tracked": sum(r["tracked"] for r in rows),
        "reads_per_tag_s": float(sum(r["reads"] for r in rows) / max(len(visitors), 1) / max(duration, 1e-9)),
        "mean_error_m": float(np.mean(errors)) if errors.size else None,
        "mean_visitor_error_m": float(np.mean(means)) if means else None,
        "worst_visitor_error_m": float(np.max(means)) if means else None,
        "worst_visitor_two_pair_error_m": float(np.max(two_pair)) if two_pair else None,
        "coverage_1sigma": covered / sigmas if sigmas else None,
        "reference_in_output": any(t.epc.lower() in references for t in result.tracks),
        "runtime_s": result.runtime_s, "duration_s": duration, "engine": result.engine, "workers": result.workers,
        "per_visitor": rows,
    }


def _tracks_doc(result: Any) -> list[dict[str, Any]]:
    return [t.to_json() for t in result.tracks]


# -- experiments ----------------------------------------------------------------------------


def speed(recordings: Recordings, plan: tuple[tuple[Scene, tuple[tuple[str, int], ...]], ...]) -> list[dict[str, Any]]:
    """Each scene tracked on each of its (engine, workers); identical tracks checked against the first."""
    rows = []
    for scene, runs in plan:
        path = recordings.path(scene)
        reference = None
        for engine, workers in runs:
            result = track(path, engine, workers)
            tags = len({t.epc for t in result.tracks})
            doc = _tracks_doc(result)
            reference = doc if reference is None else reference
            rows.append({"scene": asdict(scene), "engine": engine, "workers": workers, "tags": tags,
                         "reads": result.reads, "duration_s": result.duration_s, "runtime_s": result.runtime_s,
                         "startup_s": result.startup_s, "real_time_factor": result.duration_s / result.runtime_s,
                         "tags_x_real_time_per_core": tags * result.duration_s / (result.runtime_s * workers),
                         "same_tracks_as_first_run": doc == reference})
            _say(f"  speed {scene.name} {engine} x{workers}: {rows[-1]['real_time_factor']:.2f}x real time, "
                 f"{rows[-1]['tags_x_real_time_per_core']:.1f} tags x real time per core")
    return rows


def driver_rate(path: Path) -> dict[str, Any]:
    """The driver alone on ``path``: decoding, the EPC split and the routing, no tracker."""
    from fg_rfid.fixed.all_tags.fleet import installation_calibration
    from fg_rfid.fixed.all_tags.routing import Router
    from fg_rfid.recording import open_recording

    rec = open_recording(path)
    router = Router(installation_calibration(rec.setup))
    reads, routed_bytes, wall = 0, 0, 0.0
    tic = time.perf_counter()
    for piece in rec.epc_slices(100_000_000):
        routed = router.route(piece)
        wall += time.perf_counter() - tic
        reads += len(piece)
        # what the engines send: measured, not timed (the engines pickle while workers track)
        routed_bytes += len(pickle.dumps(routed, protocol=pickle.HIGHEST_PROTOCOL))
        tic = time.perf_counter()
    return {"recording": path.name, "reads": reads, "wall_s": wall, "reads_per_s": reads / wall,
            "routed_bytes_per_read": routed_bytes / max(reads, 1)}


def memory_probe(path: str, seconds: float) -> dict[str, Any]:
    """Resident memory per live tracker: the first ``seconds`` of ``path`` through an in-process fleet.

    A first fleet over the recording's first ``WARM_UP_S`` loads GTSAM and compiles the
    kernels and is closed; the resident memory then is the base line, and what the second
    fleet adds to it, over its live trackers at the end, is the memory per live tag.
    """
    import gc

    from fg_rfid.fixed.all_tags import Fleet
    from fg_rfid.fixed.all_tags.offline import open_all_tags

    page = os.sysconf("SC_PAGE_SIZE")

    def resident() -> int:
        return int(Path("/proc/self/statm").read_text().split()[1]) * page

    rec, model = open_all_tags(path)

    def run(until_s: float) -> tuple[int, list[tuple[float, int, int]]]:
        samples = []
        with Fleet(rec.setup, model, live=False) as fleet:
            t0 = None
            for chunk in rec.read_chunks(chunk_size=512):
                t0 = int(chunk.t_ns[0]) if t0 is None else t0
                if (int(chunk.t_ns[-1]) - t0) * 1e-9 > until_s:
                    break
                fleet.push(chunk)
                samples.append(((int(chunk.t_ns[-1]) - t0) * 1e-9, fleet.live_tags, resident()))
            return fleet.live_tags, samples

    run(WARM_UP_S)
    gc.collect()
    base = resident()
    live, samples = run(seconds)
    end = samples[-1][2] if samples else base
    if not live:
        raise RuntimeError(f"{path}: no tag was read in its first {seconds:g} s")
    return {"recording": Path(path).name, "seconds": seconds, "live_tags": live, "rss_base_bytes": base,
            "rss_end_bytes": end, "bytes_per_live_tag": (end - base) / live,
            "samples": samples[:: max(len(samples) // 50, 1)]}


def memory(recordings: Recordings, scene: Scene, seconds: float) -> dict[str, Any]:
    """:func:`memory_probe` in a fresh interpreter (a process shared with other runs would count their memory)."""
    code = ("import json, sys; from comparisons.museum import memory_probe; "
            f"print(json.dumps(memory_probe({str(recordings.path(scene))!r}, {seconds!r})))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"the memory probe failed: {done.stderr.strip()[-400:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def accuracy(recordings: Recordings, scenes: tuple[Scene, ...], workers: int = 2) -> list[dict[str, Any]]:
    rows = []
    for scene in scenes:
        path = recordings.path(scene)
        row = {"scene": asdict(scene), **score(path, track(path, "local", workers))}
        rows.append(row)
        _say(f"  accuracy {scene.name}: {row['tracked']}/{row['visitors']} tracked, mean {row['mean_error_m']}")
    return rows


def fifty(recordings: Recordings, scene: Scene) -> dict[str, Any]:
    """The second acceptance row: 2 workers, local and ray, same tracks."""
    path = recordings.path(scene)
    local = track(path, "local", 2)
    ray = track(path, "ray", 2)
    return {"scene": asdict(scene), "local": score(path, local), "ray_runtime_s": ray.runtime_s,
            "ray_real_time_factor": ray.duration_s / ray.runtime_s,
            "local_real_time_factor": local.duration_s / local.runtime_s,
            "same_tracks": _tracks_doc(local) == _tracks_doc(ray)}


# -- the projection ---------------------------------------------------------------------------


def projection(doc: dict[str, Any]) -> dict[str, Any]:
    """The cluster a ``SITE_TAGS`` site needs, from this run's measurements (every step kept)."""
    ray_rows = [r for r in doc["speed"] if r["engine"] == "ray" and r["workers"] == 2]
    biggest = max(ray_rows, key=lambda r: r["tags"])
    per_core = biggest["tags_x_real_time_per_core"]
    core_s_per_tag_s = 1.0 / per_core
    reads_per_tag_s = biggest["reads"] / (biggest["tags"] * biggest["duration_s"])
    tracker_cores = SITE_TAGS * core_s_per_tag_s * SITE_REAL_TIME_FACTOR
    memory_per_tag = doc["memory"]["bytes_per_live_tag"]
    site_reads_s = SITE_TAGS * reads_per_tag_s
    driver = doc["driver"]
    driver_share = site_reads_s * SITE_REAL_TIME_FACTOR / driver["reads_per_s"]
    nodes = math.ceil((tracker_cores + math.ceil(driver_share)) / NODE_CORES)
    limit = ("the driver: one process reads, splits and routes every read of a stream, and the site's reads "
             "outrun one" if driver_share > 1 else "the trackers' cores: one driver keeps up with the site's reads")
    return {
        "from_row": f"{biggest['tags']} tags, ray, 2 workers", "tags_x_real_time_per_core": per_core,
        "core_s_per_tag_s": core_s_per_tag_s, "reads_per_tag_s": reads_per_tag_s, "site_tags": SITE_TAGS,
        "real_time_factor": SITE_REAL_TIME_FACTOR, "tracker_cores": tracker_cores,
        "memory_per_tag_bytes": memory_per_tag, "memory_gb": SITE_TAGS * memory_per_tag / 1e9,
        "site_reads_per_s": site_reads_s, "driver_reads_per_s": driver["reads_per_s"], "drivers_needed": driver_share,
        "object_store_mb_s": site_reads_s * driver["routed_bytes_per_read"] / 1e6, "node_cores": NODE_CORES,
        "nodes": nodes, "limit": limit,
    }


def _projection_text(f: dict[str, Any]) -> list[str]:
    return [
        f"From the speed row with the most tags on Ray ({f['from_row']}): {f['tags_x_real_time_per_core']:.1f} tags "
        f"x real time per core, i.e. one tag costs 1 / {f['tags_x_real_time_per_core']:.1f} = "
        f"{f['core_s_per_tag_s']:.4f} core-seconds per second of reads, at {f['reads_per_tag_s']:.1f} reads a second per tag.",
        "",
        f"- Trackers: {f['site_tags']} tags x {f['core_s_per_tag_s']:.4f} core-s/s x {f['real_time_factor']:g} "
        f"(the acceptance row's {f['real_time_factor']:g}x real time) = **{f['tracker_cores']:.0f} cores**.",
        f"- Memory: {f['site_tags']} live trackers x {f['memory_per_tag_bytes'] / 1e6:.2f} MB = "
        f"**{f['memory_gb']:.1f} GB** over the actors.",
        f"- Reads: {f['site_tags']} x {f['reads_per_tag_s']:.1f} = {f['site_reads_per_s']:.0f} reads/s; one driver "
        f"decodes, splits and routes {f['driver_reads_per_s']:.0f} reads/s, so the site needs "
        f"{f['site_reads_per_s']:.0f} x {f['real_time_factor']:g} / {f['driver_reads_per_s']:.0f} = "
        f"**{f['drivers_needed']:.2f} drivers**; the routed slices put {f['object_store_mb_s']:.1f} MB/s "
        "through Ray's object store.",
        f"- Nodes of {f['node_cores']} cores: ceil(({f['tracker_cores']:.0f} + {math.ceil(f['drivers_needed'])}) / "
        f"{f['node_cores']}) = **{f['nodes']}**.",
        "",
        f"What limits it: **{f['limit']}**. The cores go to the trackers, which spread over Ray with no "
        "limit of their own (a tag's tracker depends on no other's: one task per tag and stay); the driver is "
        "one process per stream and does not spread. A site whose reads outrun one driver splits its readers' "
        "streams among several drivers, one `track --all-tags` (or `Fleet`) each; a tag seen by two readers "
        "needs both readers in one driver, so the split follows the fields' overlaps (groups of adjoining "
        "rooms).",
    ]


# -- the report -------------------------------------------------------------------------------


def _fmt_m(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def write_report(doc: dict[str, Any], out: Path) -> None:
    m = doc["machine"]
    md = [
        "# Museum scale (issue 16)", "",
        f"Generated by `{doc['command']}` in {doc['wall_time_s'] / 60:.1f} min.", "",
        f"Machine: {m['cpu']} ({m['cpu_count']} cores), {m['platform']}; "
        + ", ".join(f"{k} {v}" for k, v in m["versions"].items()) + f", ray {doc['ray_version']}.",
        f"Load average before the run {doc['load_before']}, after {doc['load_after']} (other jobs on the cores "
        "slow every figure here).", "",
        "Recordings: `fg-rfid simulate museum`, report seeds 1001 and up (the tracker's settings were tuned on "
        "single-tag seeds 1-20 and museum seeds 1-2, none of these); ideal: `" + " ".join(CONDITIONS["ideal"])
        + " --reference-tags 0`, realistic: `" + " ".join(CONDITIONS["realistic"]) + " --reference-tags max(1, R - 1)` (one on every "
        "doorway of R readers); tracked by `track --all-tags` (fg).", "",
    ]
    scored = doc["twelve"] + [doc["fifty"]["local"]] + doc["visitors"] + doc["readers"]
    tracked, visitors = sum(r["tracked"] for r in scored), sum(r["visitors"] for r in scored)
    md += [f"Visitors tracked over every scored recording: {tracked} of {visitors}."
           + ("" if tracked else " No tag was tracked at all: this checkout's tracker does not follow tags read this "
              "sparsely (issue 16, 'Sparse reads'), and the speed rows time trackers that never start a track.") , "",
           "## The issue's acceptance rows", ""]
    rows = []
    for r in doc["twelve"]:
        goal = GOALS[f"{r['scene']['conditions']}_mean_error_m"]
        ok = r["tracked"] == r["visitors"] and r["mean_error_m"] is not None and r["mean_error_m"] <= goal \
            and not r["reference_in_output"]
        rows.append([f"12 visitors, one reader, {r['scene']['conditions']}, seed {r['scene']['seed']}, "
                     f"{r['scene']['duration_s']:g} s", f"every tag tracked, mean error <= {goal} m, no reference tag",
                     f"{r['tracked']}/{r['visitors']} tracked, {_fmt_m(r['mean_error_m'])} m, reference in output: "
                     f"{r['reference_in_output']}", ok])
    f = doc["fifty"]
    s = f["scene"]
    rows.append([f"{s['visitors']} visitors, {s['duration_s']:g} s, realistic, {s['readers']} readers, 2 workers",
                 f">= {GOALS['real_time_factor']:g}x real time", f"local {f['local_real_time_factor']:.2f}x, "
                 f"ray {f['ray_real_time_factor']:.2f}x", min(f["local_real_time_factor"], f["ray_real_time_factor"])
                 >= GOALS["real_time_factor"]])
    worst = f["local"]["worst_visitor_two_pair_error_m"]
    rows.append(["... every visitor's mean error where two pairs read the tag", f"<= {GOALS['visitor_two_pair_error_m']} m",
                 f"worst visitor {_fmt_m(worst)} m ({f['local']['tracked']}/{f['local']['visitors']} tracked)",
                 worst is not None and worst <= GOALS["visitor_two_pair_error_m"]])
    rows.append(["... `--engine ray` and `--engine local` give the same tracks", "identical", str(f["same_tracks"]),
                 f["same_tracks"]])
    md += [markdown_table(["row", "goal", "measured", "met"], rows), ""]
    md += ["## Speed: tags x real time per core", "",
           "Tags times the recording's length over the run's time (one streaming pass: decoding, splitting, "
           "tracking) times its workers; the engine's start (processes, a local Ray) is apart.", "",
           markdown_table(["visitors", "readers", "length (s)", "engine", "workers", "reads", "run (s)", "start (s)",
                           "x real time", "tags x real time per core", "same tracks"],
                          [[r["scene"]["visitors"], r["scene"]["readers"], r["duration_s"], r["engine"], r["workers"],
                            r["reads"], r["runtime_s"], r["startup_s"], r["real_time_factor"],
                            r["tags_x_real_time_per_core"], r["same_tracks_as_first_run"]] for r in doc["speed"]]), "",
           f"The driver alone (decode, split by EPC, route; {doc['driver']['recording']}): "
           f"{doc['driver']['reads_per_s']:.0f} reads/s, {doc['driver']['routed_bytes_per_read']:.0f} bytes "
           "per read once routed (pickled).", ""]
    mem = doc["memory"]
    md += ["## Memory per live tag", "",
           f"{mem['recording']}, first {mem['seconds']:g} s in one process: {mem['live_tags']} live trackers, "
           f"resident memory {mem['rss_base_bytes'] / 1e6:.0f} MB after a warm-up fleet, "
           f"{mem['rss_end_bytes'] / 1e6:.0f} MB at the end: **{mem['bytes_per_live_tag'] / 1e6:.2f} MB per live tag** "
           "(the fixed-lag window, the calibration, the tracker's history for the offline solution).", ""]
    for title, key in (("visitors (one reader: the read rate shared among them)", "visitors"),
                       ("readers (12 visitors a reader)", "readers")):
        md += [f"## Accuracy per tag against the number of {title}", "",
               markdown_table(["visitors", "readers", "length (s)", "tracked", "reads/s per tag", "mean error (m)",
                               "mean per visitor (m)", "worst visitor (m)", "worst visitor, two pairs (m)",
                               "1-sigma coverage"],
                              [[r["scene"]["visitors"], r["scene"]["readers"], r["scene"]["duration_s"],
                                f"{r['tracked']}/{r['visitors']}", r["reads_per_tag_s"], r["mean_error_m"],
                                r["mean_visitor_error_m"], r["worst_visitor_error_m"],
                                r["worst_visitor_two_pair_error_m"], r["coverage_1sigma"]] for r in doc[key]]), ""]
    md += ["## Projection: a site of 5,000 tags on Ray", "", *_projection_text(doc["projection"]), ""]
    (out / "README.md").write_text("\n".join(md) + "\n")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="short recordings, two sizes (a check, not the figures)")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    out = args.out or RESULTS_DIR / ("museum-quick" if args.quick else "museum")
    out.mkdir(parents=True, exist_ok=True)
    p = plan(args.quick)
    tic = time.perf_counter()
    try:
        from importlib.metadata import version

        ray_version = version("ray")
    except Exception:  # noqa: BLE001 - reported as missing; the ray rows then fail loudly
        ray_version = "not installed"
    doc: dict[str, Any] = {"machine": machine_info(), "ray_version": ray_version, "quick": args.quick,
                           "command": "python -m comparisons.museum" + (" --quick" if args.quick else ""),
                           "load_before": os.getloadavg()}
    import ray

    # one local Ray for every run (the engine uses the Ray it finds; its tasks and actors
    # take ``workers`` CPUs at a time), started before the clock of any run
    ray.init(num_cpus=max(w for _, runs in p.speed for _, w in runs), include_dashboard=False, log_to_driver=False,
             configure_logging=False)
    with tempfile.TemporaryDirectory() as tmp:
        recordings = Recordings(Path(tmp))
        _say("acceptance: 12 visitors ...")
        doc["twelve"] = accuracy(recordings, p.twelve)
        _say("acceptance: 50 visitors ...")
        doc["fifty"] = fifty(recordings, p.fifty)
        _say("speed ...")
        doc["speed"] = speed(recordings, p.speed)
        doc["driver"] = driver_rate(recordings.path(p.speed[-1][0]))
        _say("memory ...")
        doc["memory"] = memory(recordings, p.memory, p.memory_s)
        _say("accuracy against visitors and readers ...")
        doc["visitors"] = accuracy(recordings, p.visitors)
        doc["readers"] = accuracy(recordings, p.readers)
        doc["simulation_s"] = recordings.simulation_s
    ray.shutdown()
    doc["projection"] = projection(doc)
    doc["load_after"] = os.getloadavg()
    doc["wall_time_s"] = time.perf_counter() - tic
    (out / "results.json").write_text(json.dumps(doc, indent=1, default=json_default) + "\n")
    write_report(doc, out)
    _say(f"wrote {out / 'README.md'}")


if __name__ == "__main__":
    main()
