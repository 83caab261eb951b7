"""The ``fg-rfid`` command line (docs/contract.md sections 3 and 4; ``docs/cli.md``).

Argument parsing and printing only: each subcommand calls one library function that a user can
call from Python too. Errors a user can cause print one line on stderr and exit with status 2;
set ``FG_RFID_DEBUG=1`` to see a traceback instead. Every subcommand takes ``--quiet`` and
``--verbose`` (``fg_rfid.progress``): progress bars appear only when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from fg_rfid import __version__, progress
from fg_rfid.errors import EstimationError, FgRfidError, ImportFormatError

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 70
DEFAULT_SERVE_PORT = 8765


def _print_json(document: Any) -> None:
    json.dump(document, sys.stdout, indent=1, allow_nan=False)
    sys.stdout.write("\n")


# -- info -------------------------------------------------------------------------------


def _cmd_info(args: argparse.Namespace) -> None:
    from fg_rfid.recording import summarize

    summary = summarize(args.file)
    if args.json:
        _print_json(summary.to_json())
        return
    s = summary
    print(f"{s.path}")
    print(f"  mode        {s.mode} (phase wrap {s.phase_wrap_rad:.4f} rad)")
    print(f"  duration    {s.duration_s:.3f} s")
    if s.target_epc:
        print(f"  target EPC  {s.target_epc}")
    print("  topics")
    for topic, n in s.topics.items():
        if topic not in s.foreign_topics:
            print(f"    {topic:<22} {n:>9} messages")
    if s.foreign_topics:
        print("  foreign topics (not part of the format; skipped)")
        for topic, f in s.foreign_topics.items():
            print(f"    {topic:<22} {f.messages:>9} messages  ({f.message_encoding}, schema {f.schema or 'none'})")
    print(f"  EPCs        {len(s.epcs)}")
    for epc, n in list(s.epcs.items())[:20]:
        print(f"    {epc:<26} {n:>9} reads")
    if len(s.epcs) > 20:
        print(f"    ... and {len(s.epcs) - 20} more")
    freqs = ", ".join(f"{f / 1e6:.3f}" for f in s.frequencies_hz[:12])
    more = f" ... ({len(s.frequencies_hz)} in all)" if len(s.frequencies_hz) > 12 else ""
    print(f"  frequencies {freqs}{more} MHz")
    print(f"  antennas    {', '.join(str(a) for a in s.antennas)}")


# -- simulate ---------------------------------------------------------------------------


def _wrap(text: str) -> float:
    return math.pi if text == "pi" else 2.0 * math.pi


def _cmd_simulate(args: argparse.Namespace) -> None:
    from fg_rfid import sim

    if args.kind == "museum":
        _simulate_museum(args)
        return
    common = {
        "phase_wrap_rad": _wrap(args.wrap),
        "channel_plan": args.channel_plan,
        "phase_sigma_rad": args.phase_noise,
        "random_pi": args.random_pi,
        "second_tag": args.second_tag,
    }
    if args.scatterers is not None:
        common["scatterers"] = args.scatterers
    if args.kind == "handheld":
        result = sim.simulate_handheld(
            args.scenario, args.seed, args.out, tag_height_offset_m=args.tag_height_offset,
            radius_m=args.radius, **common,
        )
        counts = {topic: len(msgs) for topic, msgs in result.messages.items()}
    else:
        if args.duration is not None:
            common["duration_s"] = args.duration
        result = sim.simulate_fixed(
            args.path, args.seed, args.out, arrangement=args.arrangement, keep_messages=False,
            reference_tags=args.reference_tags, random_offsets=args.random_offsets,
            dropouts_per_min=args.dropouts_per_min, **common,
        )
        counts = result.counts
    if args.json:
        _print_json({"out": str(args.out), "messages": counts})
    else:
        listing = ", ".join(f"{topic} {n}" for topic, n in counts.items())
        print(f"wrote {args.out}: {listing}")


def _simulate_museum(args: argparse.Namespace) -> None:
    from fg_rfid.sim import simulate_museum

    options: dict[str, Any] = {
        "readers": args.readers, "channel_plan": args.channel_plan, "scatterers": args.scatterers,
        "reference_tags": args.reference_tags, "random_offsets": args.random_offsets,
        "dropouts_per_min": args.dropouts_per_min, "other_bodies_block": not args.no_crowd_blocking,
    }
    if args.duration is not None:
        options["duration_s"] = args.duration
    result = simulate_museum(args.visitors, args.seed, args.out, reader_logs=args.reader_logs, **options)
    logs = {name: str(path) for name, path in result.reader_logs.items()}
    if args.json:
        _print_json({"out": str(args.out), "messages": result.counts, "reader_logs": logs})
    else:
        listing = ", ".join(f"{topic} {n}" for topic, n in result.counts.items())
        print(f"wrote {args.out}: {listing}")
        for name, path in logs.items():
            print(f"  {name}'s own log: {path}")


# -- locate / track ---------------------------------------------------------------------


def _platform_options(args: argparse.Namespace) -> dict[str, Any]:
    """``--platform``: the known_trajectory estimator's options with the platform calibration,
    checked against the recording (its mode and ports); no options without ``--platform``."""
    if args.platform is None:
        return {}
    from fg_rfid.known_trajectory.calibration import PlatformCalibration
    from fg_rfid.recording import open_recording

    calibration = PlatformCalibration.load(args.platform)
    recording = open_recording(args.file)
    if recording.setup.mode != "known_trajectory":
        raise EstimationError(
            f"--platform calibrates a moving platform's antennas: {args.file} is a {recording.setup.mode} recording, "
            "not known_trajectory; leave --platform out"
        )
    return {"options": calibration.options(recording.setup)}


def _cmd_locate(args: argparse.Namespace) -> None:
    options = _platform_options(args)
    if args.all_tags:
        _locate_all_tags(args, options)
        return
    from fg_rfid.handheld.locate import locate

    with progress.stages(f"locate {os.path.basename(args.file)}", 2 if args.out else 1) as report:
        report.stage(f"locating ({args.method})")
        result = locate(args.file, method=args.method, epc=args.epc, **options)
        if args.out:
            from fg_rfid.export.foxglove import export_locate

            report.stage(f"writing {args.out}")
            export_locate(args.file, result, args.out)
    for line in result.warnings:
        progress.note(f"fg-rfid locate: warning: {line}")
    if args.json:
        _print_json(result.to_json())
        return
    print(f"{result.method} on {result.mode} recording, EPC {result.epc} ({result.runtime_s:.3f} s)")
    for e in result.estimates:
        weak = " (weak)" if e.weak else ""
        if not e.located:
            print(f"  scan {e.scan}: no estimate{weak}")
            continue
        sd = "" if e.sigma_distance_m is None else f" +- {e.sigma_distance_m:.2f}"
        sb = "" if e.sigma_bearing_deg is None else f" +- {e.sigma_bearing_deg:.1f}"
        print(f"  scan {e.scan}: distance {e.distance_m:.2f}{sd} m, bearing {e.bearing_deg:+.1f}{sb} deg{weak}")
    if result.target is not None:
        t = result.target
        sx = "" if t.sigma_x is None else f" (sigma {t.sigma_x:.3f}, {t.sigma_y:.3f})"
        z = "" if t.z is None else f", z {t.z:.3f} m"
        print(f"  target ({t.frame} frame): x {t.x:.3f} m, y {t.y:.3f} m{sx}{z}")


def _locate_all_tags(args: argparse.Namespace, options: dict[str, Any]) -> None:
    from fg_rfid.known_trajectory import locate_all_tags

    if args.method != "fg" or args.epc is not None:
        raise EstimationError("--all-tags locates every tag with the factor graph: leave out --epc and --method")
    with progress.stages(f"locate {os.path.basename(args.file)} --all-tags", 2 if args.out else 1) as report:
        report.stage("locating every tag")
        result = locate_all_tags(args.file, **options)
        if args.out:
            from fg_rfid.export.foxglove import export_all_targets

            report.stage(f"writing {args.out}")
            export_all_targets(args.file, result, args.out)
    if args.json:
        _print_json(result.to_json())
        return
    print(f"fg on known_trajectory recording, {len(result.targets)} tags ({result.runtime_s:.2f} s)")
    for t in result.targets:
        d = t.to_json()
        if d["x"] is None:
            print(f"  {t.epc}: not located ({t.error})")
            continue
        z = "" if d["z"] is None else f", z {d['z']:.3f} (sigma {d['sigma_z']:.3f})"
        flag = f", ambiguous: other side {d['other_side_probability']:.2f}" if d.get("ambiguous") else ""
        print(f"  {t.epc}: x {d['x']:.3f} m, y {d['y']:.3f} m (sigma {d['sigma_x']:.3f}, {d['sigma_y']:.3f}){z}{flag}")


def _cmd_calibrate_platform(args: argparse.Namespace) -> None:
    from fg_rfid.errors import CalibrationFileError
    from fg_rfid.known_trajectory.calibration import calibrate_platform, load_known_positions

    if os.path.abspath(args.out) == os.path.abspath(args.file):
        raise CalibrationFileError(f"--out {args.out} is the recording itself: name another file for the calibration")
    known = None if args.known is None else load_known_positions(args.known, os.path.basename(args.file))
    with progress.stages(f"calibrate-platform {os.path.basename(args.file)}", 2) as report:
        report.stage("locating the known tags with each setting")
        calibration = calibrate_platform(args.file, known)
        report.stage(f"writing {args.out}")
        calibration.save(args.out)
    if args.json:
        _print_json(calibration.to_json())
        return
    m = calibration.rssi_height
    gains = ", ".join(f"port {p} {g:+.2f} dB" for p, g in m.port_gain_db)
    print(f"wrote {args.out}: {calibration.known_tags} known tags of {calibration.source}, setting {calibration.setting!r}")
    print(f"  systematic sigma {calibration.systematic_sigma_m:.3f} m, in the height {calibration.height_systematic_sigma_m:.3f} m")
    print(f"  RSSI against elevation: {gains}; curvature {m.elevation_curvature_db:.1f} dB/rad^2, "
          f"tilt {math.degrees(m.tilt_rad):+.1f} deg, sigma {m.sigma_db:.2f} dB, window {m.window_deg:g} deg")


def _cmd_merge_platform(args: argparse.Namespace) -> None:
    from fg_rfid.known_trajectory.platform import merge_platform

    antennas, counts = merge_platform(args.inputs, args.out)
    if args.json:
        _print_json({"out": str(args.out), "antennas": [a.setup_entry() for a in antennas], "messages": counts})
        return
    print(f"wrote {args.out}: " + ", ".join(f"{topic} {n}" for topic, n in counts.items()))
    for a in antennas:
        print(f"  port {a.port} ({a.source}): x {a.x:+.3f} y {a.y:+.3f} z {a.z:+.3f} m, yaw {a.yaw_rad:+.3f} rad")


def _cmd_track(args: argparse.Namespace) -> int | None:
    if args.three_d and args.method != "fg":
        raise EstimationError(f"--3d needs --method fg: {args.method} maps to positions in the tag's plane")
    options = {"state_dim": 3} if args.three_d else {}
    if args.all_tags:
        return _track_all_tags(args, options)
    for flag, value in (("--engine", args.engine), ("--workers", args.workers), ("--ray-address", args.ray_address)):
        if value is not None:
            raise EstimationError(f"{flag} goes with --all-tags (one tracker per tag on an engine); add --all-tags, or leave {flag} out")
    if args.live:
        return _track_live(args, options)
    for flag, value in (("--speed", args.speed), ("--serve", args.serve)):
        if value is not None:
            raise EstimationError(f"{flag} goes with --live (a replay as the positions are estimated); add --live, or leave {flag} out")
    from fg_rfid.fixed.track import track

    outputs = sum(1 for o in (args.out, args.tum, args.plot) if o)
    with progress.stages(f"track {os.path.basename(args.file)}", 1 + outputs) as report:
        report.stage(f"tracking ({args.method})")
        result = track(args.file, method=args.method, epc=args.epc, model=args.model, **options)
        _write_track_outputs(args, result, report)
    if args.json:
        _print_json(result.to_json())
        return
    print(f"{result.method}: {len(result.positions)} positions of EPC {result.epc} ({result.runtime_s:.3f} s)")
    t0 = result.positions[0].t_ns if result.positions else 0
    for p in result.positions:
        sig = "" if p.sigma_x is None else f"  sigma ({p.sigma_x:.3f}, {p.sigma_y:.3f})"
        height = "" if p.z is None else f"  z {p.z:6.3f} m" + ("" if p.sigma_z is None else f" (sigma {p.sigma_z:.3f})")
        print(f"  t {(p.t_ns - t0) * 1e-9:8.2f} s  x {p.x:6.3f} m  y {p.y:6.3f} m{sig}{height}")


def _track_all_tags(args: argparse.Namespace, options: dict[str, Any]) -> int | None:
    """``track --all-tags``: every EPC but the reference tags, one tracker per tag on an engine."""
    for flag, value in (("--epc", args.epc), ("--plot", args.plot), ("--tum", args.tum), ("--serve", args.serve)):
        if value is not None:
            raise EstimationError(f"--all-tags tracks every tag: {flag} is for one tag; leave it out")
    engine = args.engine or "local"
    if args.ray_address is not None and engine != "ray":
        raise EstimationError("--ray-address names a Ray cluster: it goes with --engine ray")
    if args.live:
        return _track_all_tags_live(args, engine, options)
    if args.speed is not None:
        raise EstimationError("--speed goes with --live (a replay as the positions are estimated); add --live, or leave --speed out")
    from fg_rfid.fixed.all_tags import track_all_tags

    result = track_all_tags(args.file, args.method, engine=engine, workers=args.workers, ray_address=args.ray_address,
                            model=args.model, **options)
    if args.out:
        from fg_rfid.export.foxglove import export_all_tags

        with progress.stages(f"track {os.path.basename(args.file)}", 1) as report:
            report.stage(f"writing {args.out}")
            export_all_tags(args.file, result.tracks, args.out)
    failed = [t for t in result.tracks if t.error is not None]
    if failed:
        progress.note(f"fg-rfid track: warning: {len(failed)} of {len(result.tracks)} tracks have an error "
                      f"(first: {failed[0].epc} track {failed[0].track}: {failed[0].error})")
    if args.json:
        _print_json(result.to_json())
        return None
    tags = len({t.epc for t in result.tracks})
    print(f"{result.method} on {result.engine} ({result.workers} worker(s)): {tags} tags, {len(result.tracks)} tracks, "
          f"{result.duration_s:.1f} s of reads in {result.runtime_s:.2f} s")
    for t in result.tracks:
        if not t.positions:
            print(f"  {t.epc} track {t.track}: {t.reads} reads, no positions ({t.error})")
            continue
        span = (t.positions[-1].t_ns - t.positions[0].t_ns) * 1e-9
        print(f"  {t.epc} track {t.track}: {t.reads} reads, {len(t.positions)} positions over {span:.1f} s")
    return None


def _track_all_tags_live(args: argparse.Namespace, engine: str, options: dict[str, Any]) -> int | None:
    """``track --all-tags --live``: the recording replayed at its pace (``--speed``) through
    the fleet, one JSON line per position on stdout as it is estimated (``epc``, ``track``,
    then the position's fields); Ctrl-C ends the replay with the positions so far (exit 130)."""
    if args.method != "fg":
        raise EstimationError(
            f"--live needs --method fg: {args.method} averages 5 s windows of the whole recording offline"
        )
    from fg_rfid.fixed.all_tags import Fleet
    from fg_rfid.fixed.all_tags.offline import open_all_tags
    from fg_rfid.fixed.all_tags.fleet import LIVE_CHUNK_READS, LIVE_STEP_S
    from fg_rfid.fixed.streaming import replay

    rec, model = open_all_tags(args.file, "fg", args.model)
    streamed: dict[tuple[str, int], list[Any]] = {}
    interrupted = False

    def emit(points: list[Any]) -> None:
        for p in points:
            streamed.setdefault((p.epc, p.track), []).append(p.point)
            sys.stdout.write(json.dumps({"epc": p.epc, "track": p.track, **p.point.to_json()}, allow_nan=False) + "\n")
        sys.stdout.flush()

    with Fleet(rec.setup, model, engine=engine, workers=args.workers, ray_address=args.ray_address, **options) as fleet:
        try:
            for reads in replay(rec, step_s=LIVE_STEP_S, speed=args.speed or 1.0, chunk_size=LIVE_CHUNK_READS):
                emit(fleet.push(reads))
            emit(fleet.flush())
        except KeyboardInterrupt:
            interrupted = True
    if interrupted:
        print(f"fg-rfid track: interrupted after {sum(map(len, streamed.values()))} positions", file=sys.stderr)
    if args.out and streamed:
        from fg_rfid.export.foxglove import export_all_tags
        from fg_rfid.fixed.all_tags import TagTrack

        tracks = [TagTrack(epc, track, points) for (epc, track), points in sorted(streamed.items())]
        with progress.stages(f"track {os.path.basename(args.file)}", 1) as report:
            report.stage(f"writing {args.out}")
            export_all_tags(args.file, tracks, args.out)
    return 130 if interrupted else None


def _write_track_outputs(args: argparse.Namespace, result: Any, report: Any) -> None:
    """The files ``track`` writes besides its output: ``--plot``, ``--out`` (MCAP), ``--tum``."""
    if args.plot:
        report.stage(f"drawing {args.plot}")
        _plot_track(args.file, result, args.plot)
    if args.out:
        from fg_rfid.export.foxglove import export_track

        report.stage(f"writing {args.out}")
        export_track(args.file, result, args.out)
    if args.tum:
        from fg_rfid.export.tum import write_track_tum
        from fg_rfid.recording import open_recording

        report.stage(f"writing {args.tum}")
        write_track_tum(args.tum, result, open_recording(args.file).setup.tag_height_m or 0.0)


def _track_live(args: argparse.Namespace, options: dict[str, Any]) -> int | None:
    """``track --live``: replays the recording at its pace, one line per position as it is
    estimated (``t_s x y sigma_x sigma_y``, then ``z sigma_z`` with ``--3d``; t from the first
    read); with ``--json`` the lines go to stderr and the positions to one JSON document at the
    end. ``--serve [PORT]`` also publishes every position over Foxglove's WebSocket protocol on
    the loopback interface. Ctrl-C ends the replay with the positions so far (exit 130)."""
    if args.method != "fg":
        raise EstimationError(
            f"--live needs --method fg: {args.method} averages 5 s windows of the whole recording offline"
        )
    from fg_rfid.estimate import TrackResult
    from fg_rfid.fixed.inputs import open_fixed
    from fg_rfid.fixed.streaming import track_live

    fixed = open_fixed(args.file, args.epc, args.model, train_missing=False)
    epc = fixed.epc
    first = fixed.recording.read_chunks(chunk_size=1)
    t0_ns = int(next(first).t_ns[0])
    first.close()
    lines = sys.stderr if args.json else sys.stdout
    slept = 0.0

    def sleep(seconds: float) -> None:
        nonlocal slept
        tic = time.perf_counter()
        try:
            time.sleep(seconds)
        finally:
            slept += time.perf_counter() - tic

    positions = []
    server = None
    if args.serve is not None:
        from fg_rfid.live_server import LiveServer

        setup = fixed.recording.setup
        server = LiveServer(setup.antenna_positions(), port=args.serve, height_m=setup.tag_height_m or 0.0)
        progress.note(f"fg-rfid track: serving positions on {server.url} (Foxglove: Open connection, Foxglove WebSocket)")
    stream = track_live(fixed, realtime=True, speed=args.speed or 1.0, sleep=sleep, **options)
    tic = time.perf_counter()
    interrupted = False
    try:
        for p in stream:
            positions.append(p)
            # One write per line: print() writes the text and the newline apart, and a Ctrl-C
            # between them tore the last line, which the interruption notice then continued.
            lines.write(_live_line(p, t0_ns) + "\n")
            lines.flush()
            if server is not None:
                server.publish(p)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stream.close()
        if server is not None:
            server.close()
    # the tracker's own time: the replay's waits left out
    result = TrackResult(method="fg", epc=epc, runtime_s=time.perf_counter() - tic - slept, positions=positions)
    if interrupted:
        print(f"fg-rfid track: interrupted after {len(positions)} positions", file=sys.stderr)
    outputs = sum(1 for o in (args.out, args.tum, args.plot) if o)
    if positions and outputs:
        with progress.stages(f"track {os.path.basename(args.file)}", outputs) as report:
            _write_track_outputs(args, result, report)
    if args.json:
        _print_json(result.to_json())
    return 130 if interrupted else None


def _live_line(p: Any, t0_ns: int) -> str:
    """``t_s x y sigma_x sigma_y [z sigma_z]`` in seconds and metres; ``nan`` for a missing sigma."""
    def num(value: float | None) -> float:
        return math.nan if value is None else value

    line = f"{(p.t_ns - t0_ns) * 1e-9:9.2f} {p.x:8.3f} {p.y:8.3f} {num(p.sigma_x):7.3f} {num(p.sigma_y):7.3f}"
    return line if p.z is None else f"{line} {p.z:8.3f} {num(p.sigma_z):7.3f}"


def _cmd_guide(args: argparse.Namespace) -> None:
    from dataclasses import replace

    from fg_rfid.handheld.guide import guide
    from fg_rfid.plots import plot_guide

    plot = args.plot or f"guide-{args.scenario}-seed{args.seed}-{args.method}.png"
    if os.path.dirname(plot):
        os.makedirs(os.path.dirname(plot), exist_ok=True)
    result = guide(args.scenario, args.seed, method=args.method)
    plot_guide(result, plot)
    result = replace(result, png=plot)
    if args.json:
        _print_json(result.to_json())
        return
    print(f"guide {args.scenario} seed {args.seed} with {args.method}:")
    for it in result.iterations:
        e = it.estimate
        print(
            f"  scan {it.scan}: estimate {e.distance_m:.2f} m at {e.bearing_deg:+.1f} deg; "
            f"true {it.true_distance_m:.2f} m at {it.true_bearing_deg:+.1f} deg "
            f"(errors {it.distance_error_m:+.2f} m, {it.bearing_error_deg:+.1f} deg)"
        )
    verdict = "reached the tag" if result.success else "did not reach the tag"
    print(f"  {verdict}: {result.final_true_distance_m:.2f} m from it after {len(result.iterations)} scans; walk drawn in {plot}")


# -- import -------------------------------------------------------------------------------


def _cmd_import(args: argparse.Namespace) -> None:
    from fg_rfid.importers import import_logs

    with progress.stages(f"import {len(args.inputs)} {args.format} log(s)", None) as stages:
        report = import_logs(
            args.format, args.inputs, args.out, setup=args.setup, imu=args.imu, commands=args.commands,
            mapping=args.map, hop_table=args.hop_table, readers=args.readers, progress=stages.stage,
        )
    if args.json:
        _print_json(report.to_json())
    else:
        print(report.to_text())
    if args.strict and report.rejected:
        # a strict import leaves no recording that silently lacks rows
        os.remove(args.out)
        raise ImportFormatError(
            f"{len(report.rejected)} row(s) rejected (--strict): {args.out} was not kept; the report lists them"
        )


def _plot_track(path: str, result: Any, png: str) -> None:
    import numpy as np

    from fg_rfid.plots import plot_track
    from fg_rfid.recording import open_recording

    rec = open_recording(path)
    truth = rec.truth_tag_positions()
    mine = np.char.lower(truth.epc.astype(str)) == result.epc.lower()
    truth = truth.select(mine)
    antennas = np.array([[a[0], a[1]] for a in rec.setup.antenna_positions().values()])
    if os.path.dirname(png):
        os.makedirs(os.path.dirname(png), exist_ok=True)
    plot_track(result, png, truth.t_ns, np.stack([truth.x, truth.y], axis=1), antennas, rec.setup.area)


# -- train-nn / bench ---------------------------------------------------------------------


def _cmd_train_nn(args: argparse.Namespace) -> None:
    from nn_init.cache import cache_path, trainer

    geometry = _training_geometry(args.geometry)
    out = args.out or str(cache_path(geometry))
    kwargs = {"seed": args.seed, "target_mean_error_m": args.target_error, "max_epochs": args.max_epochs}
    if args.grid_step is not None:
        kwargs["grid_step_m"] = args.grid_step
    if args.background:
        from nn_init.background import start_training

        job = start_training(geometry, out, kwargs, cold=args.cold)
        state = "already training" if job.already_running else "training in the background"
        if args.json:
            _print_json({"out": str(job.out), "geometry_fingerprint": geometry.fingerprint(), "pid": job.pid,
                         "log": str(job.log), "already_running": job.already_running})
        else:
            print(f"{state} (pid {job.pid}) into {job.out}; progress in {job.log}")
        return
    train_model = trainer()
    if not args.cold:
        from nn_init.cache import warm_start_for

        kwargs["warm_start"] = warm_start_for(geometry)
        if kwargs["warm_start"] is not None:
            progress.note(f"fg-rfid train-nn: starting from the network of {kwargs['warm_start'].geometry.name!r} "
                          "(the nearest known one; --cold starts from random weights)")
    shown = progress.bars_wanted() or progress.verbosity() == progress.VERBOSE
    report = train_model(geometry, out, progress=shown, **kwargs)
    if args.json:
        _print_json({"out": out, "geometry_fingerprint": geometry.fingerprint(), **report.to_json()})
    else:
        print(f"wrote {out} (geometry {geometry.fingerprint()}): {report}")


def _training_geometry(source: str) -> Any:
    """``train-nn``'s geometry: a fixed-mode recording's (``.mcap``), else a name or a file."""
    if source.lower().endswith(".mcap"):
        from fg_rfid.fixed.inputs import recording_geometry
        from fg_rfid.recording import open_recording

        recording = open_recording(source)
        recording.require_mode("fixed")
        return recording_geometry(recording)
    from fg_rfid.geometry import geometry_named

    return geometry_named(source)


def _cmd_bench(args: argparse.Namespace) -> int:
    from fg_rfid.bench import run_bench

    if args.stress:
        return run_bench(quick=args.quick, out=args.out, workers=args.workers, module="comparisons.stress")
    verbosity = {progress.QUIET: ["--quiet"], progress.VERBOSE: ["--verbose"]}.get(progress.verbosity(), [])
    return run_bench(quick=args.quick, out=args.out, workers=args.workers, extra_args=verbosity)


# -- export -------------------------------------------------------------------------------


def _cmd_export(args: argparse.Namespace) -> None:
    from fg_rfid.export.tum import export_truth_tum

    written = export_truth_tum(args.file, args.tum, rate_hz=args.rate or None)
    if args.json:
        _print_json({"tum": written})
        return
    for epc, path in written.items():
        print(f"{epc}: {path}")


# -- parser -----------------------------------------------------------------------------


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0-65535, not {value}")
    return value


def _reader_names(text: str) -> list[str]:
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of reader names")
    return names


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, like every other error."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fg-rfid",
        description="Find and track UHF RFID tags from the phase of the reader's signal.",
    )
    parser.add_argument("--version", action="version", version=f"fg-rfid {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="summarise a recording", description="Summarise a recording: mode, duration, topics, EPCs, frequencies, antennas.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_info)

    _add_simulate(sub)

    from fg_rfid.importers import READER_FORMATS

    p = sub.add_parser("import", help="turn reader, IMU and command logs into a recording",
                       description="Turn reader logs (sllurp, Octane/ItemTest CSV, any CSV), an IMU log and handheld command markers into one recording. Every row becomes a message or is reported with its line number and why.")
    p.add_argument("format", choices=READER_FORMATS, help="the reader log's format")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="reader log file(s)")
    p.add_argument("--out", required=True, help="the .mcap file to write")
    p.add_argument("--setup", default=None, help="JSON file of setup keys (docs/contract.md section 2): mode, antennas, hop_table_hz, ...")
    p.add_argument("--imu", default=None, help="IMU log CSV: t and yaw, or gyroscope, accelerometer and magnetometer samples (Madgwick)")
    p.add_argument("--commands", default=None, help="CSV of handheld command markers: time, command, event")
    p.add_argument("--map", default=None, metavar="FIELD=COLUMN[:UNIT],...", help="column mapping of the csv format, e.g. t=time_s:s,epc=tag,phase=phase_deg:deg,frequency=freq_mhz:mhz,antenna=ant")
    p.add_argument("--hop-table", default=None, help="the reader's hop table (one frequency per line; ChannelIndex i is line i)")
    p.add_argument("--readers", type=_reader_names, default=None, metavar="NAME,...", help="each input's reader, in input order (names of the setup's antennas' \"reader\" entries); several readers are put on one clock by host timestamps or a reference tag")
    p.add_argument("--strict", action="store_true", help="exit non-zero, keeping no recording, when any row is rejected")
    p.add_argument("--json", action="store_true", help="print the counts as one JSON document")
    p.set_defaults(func=_cmd_import)

    p = sub.add_parser("locate", help="find a static tag", description="Find a static tag in a handheld or known_trajectory recording: one estimate per SCAN.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--method", choices=("fg", "pf", "scan"), default="fg", help="fg: factor graph (default); pf: the published particle filter; scan: single-scan least squares")
    p.add_argument("--epc", default=None, help="the tag (default: the setup's target_epc, or the only EPC read)")
    p.add_argument("--out", default=None, metavar="EST.mcap", help="write the recording and the estimates (Foxglove schemas) into this MCAP file")
    p.add_argument("--all-tags", action="store_true", help="known_trajectory: locate every EPC in one pass (JSON \"targets\")")
    p.add_argument("--platform", default=None, metavar="PLATFORM.json", help="known_trajectory: a platform calibration (fg-rfid calibrate-platform): its setting, "
                   "systematic sigmas and the tag's height from the RSSI of antennas at several heights")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_locate)

    p = sub.add_parser(
        "calibrate-platform",
        help="calibrate a moving platform on tags of known position",
        description="Calibrate a known_trajectory platform (several antennas, fg-rfid merge-platform) on one drive past tags of known "
        "position: the estimator setting, the systematic sigmas of the position and the height, and the antennas' RSSI against "
        "elevation, for fg-rfid locate --platform on its other drives.",
    )
    p.add_argument("file", help="the calibration drive (.mcap, known_trajectory)")
    p.add_argument("--known", default=None, metavar="KNOWN.json", help="the tags' known positions: {\"EPC\": [x, y, z]}, a list of "
                   "{\"epc\", \"x\", \"y\", \"z\"}, or a truth.json of {\"recording.mcap\": {\"EPC\": [x, y, z]}} (default: the setup's reference_tags)")
    p.add_argument("--out", required=True, metavar="PLATFORM.json", help="the calibration file to write")
    p.add_argument("--json", action="store_true", help="print the calibration as one JSON document")
    p.set_defaults(func=_cmd_calibrate_platform)

    p = sub.add_parser(
        "merge-platform",
        help="merge the recordings of several antennas on one platform",
        description="Merge single-antenna known_trajectory recordings of one drive (one per antenna, each with its "
        "boresight yaw) into one platform recording: port i is the i-th input, its offset measured from the poses.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="the recordings of one drive (.mcap), the first defines the platform frame")
    p.add_argument("--out", required=True, help="the .mcap file to write")
    p.add_argument("--json", action="store_true", help="print the antennas and counts as one JSON document")
    p.set_defaults(func=_cmd_merge_platform)

    p = sub.add_parser("track", help="track a moving tag", description="Track a moving tag in a fixed-antenna recording.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--method", choices=("fg", "nn-kf"), default="fg", help="fg: iSAM2 factor graph (default); nn-kf: the published NN + Kalman pipeline")
    p.add_argument("--epc", default=None, help="the tag (default: the setup's target_epc, or the only EPC read)")
    p.add_argument("--model", default=None, help="a trained hyperbola network (default: the shipped or cached one for the recording's geometry; without one, "
                   "fg starts from the exact hyperbola solution and nn-kf trains the network first)")
    p.add_argument("--plot", default=None, metavar="PNG", help="draw the track (against the truth, when the recording has it) with 1-sigma ellipses")
    p.add_argument("--live", action="store_true", help="replay the recording at its own pace and print each position as it is estimated: t_s x y sigma_x sigma_y (fg only; with --json on stderr)")
    p.add_argument("--speed", type=_positive_float, default=None, metavar="X", help="replay speed of --live (default 1: as recorded; 10: ten times faster)")
    p.add_argument("--serve", type=_port, nargs="?", const=DEFAULT_SERVE_PORT, default=None, metavar="PORT",
                   help=f"with --live: publish the positions over Foxglove's WebSocket protocol on 127.0.0.1:PORT (default {DEFAULT_SERVE_PORT}; 0: any free port)")
    p.add_argument("--3d", dest="three_d", action="store_true", help="estimate the tag's height too (fg: Point3 states, held near the setup's tag_height_m); adds z and sigma_z")
    p.add_argument("--out", default=None, metavar="EST.mcap", help="write the recording and the track (Foxglove schemas) into this MCAP file")
    p.add_argument("--tum", default=None, metavar="FILE", help="write the track as a TUM trajectory (t x y z qx qy qz qw), e.g. for evo_ape")
    p.add_argument("--all-tags", action="store_true", help="track every EPC but the setup's reference tags, one tracker per tag (JSON \"tracks\")")
    p.add_argument("--engine", choices=("local", "ray"), default=None,
                   help="with --all-tags: local (default: a process pool on this machine) or ray (a local Ray, or --ray-address)")
    p.add_argument("--workers", type=_positive_int, default=None, metavar="N", help="with --all-tags: processes, or the local Ray's CPUs (default: the cores; on a cluster, the actors of --live)")
    p.add_argument("--ray-address", default=None, metavar="ADDR", help="with --engine ray: the cluster (HOST:PORT, ray://HOST:PORT or auto; default: a local Ray)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_track)

    from fg_rfid.export import TRUTH_RATE_HZ

    p = sub.add_parser("export", help="export a recording's truth for trajectory scorers", description="Write the truth topics of a recording in other formats: --tum DIR writes /truth/tag_position as one TUM file per EPC (DIR/<EPC>.tum), for evo_ape tum DIR/<EPC>.tum track.tum.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--tum", required=True, metavar="DIR", help="folder for the TUM files")
    p.add_argument("--rate", type=float, default=TRUTH_RATE_HZ, metavar="HZ", help=f"resample the truth at this rate, so scorers find a truth pose within 5 ms of every estimate (default {TRUTH_RATE_HZ:g}; 0: as recorded)")
    p.add_argument("--json", action="store_true", help="print one JSON document: EPC -> file")
    p.set_defaults(func=_cmd_export)

    from fg_rfid.sim import SCENARIOS

    p = sub.add_parser("guide", help="guide a simulated user to the tag", description="Closed loop (paper 1, section III-C): after each SCAN the device instructs a TURN by the estimated bearing and a MOVE forward; a simulated user follows with a human's error.")
    p.add_argument("--scenario", required=True, choices=SCENARIOS)
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--method", choices=("fg", "pf"), default="fg", help="fg: factor graph (default); pf: the published particle filter")
    p.add_argument("--plot", default=None, metavar="PNG", help="where to draw the walk (default guide-SCENARIO-seedN-METHOD.png)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_guide)

    p = sub.add_parser("train-nn", help="train the hyperbola network", description="Train the hyperbola network (paper 2, Fig. 6) for an antenna geometry.")
    p.add_argument("geometry", help="a fixed-mode recording (.mcap: its setup's geometry), a geometry TOML/JSON file, or A, B, C, D for paper 2's arrangements")
    p.add_argument("--out", default=None, help="the model file to write (.npz; default: the model cache, where track finds it)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target-error", type=float, default=0.02, metavar="M", help="train until the mean grid error is below this (default 0.02 m)")
    p.add_argument("--max-epochs", type=int, default=None)
    p.add_argument("--grid-step", type=float, default=None, metavar="M", help="training grid spacing")
    p.add_argument("--cold", action="store_true", help="start from random weights (default: from the nearest shipped or cached network, which needs fewer steps)")
    p.add_argument("--background", action="store_true", help="train in a detached process and return at once (progress in a .log file beside the model; one training per file)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_train_nn)

    p = sub.add_parser("bench", help="run the comparisons", description="Monte Carlo comparisons of every method; writes tables, JSON and plots. Runs the comparisons of the repository checkout it is started in (or that an editable install points at).")
    p.add_argument("--quick", action="store_true", help="a small run (under two minutes)")
    p.add_argument("--out", default=None, help="output folder (default comparisons/results/bench[-quick])")
    p.add_argument("--workers", type=int, default=2, help="processes (default 2)")
    p.add_argument("--stress", action="store_true", help="the stress matrix: every estimator on conditions it was not tuned for")
    p.set_defaults(func=_cmd_bench)
    _add_verbosity(parser)
    return parser


def _add_verbosity(parser: argparse.ArgumentParser) -> None:
    """Adds ``--quiet`` / ``--verbose`` to every subcommand under ``parser``."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for command in action.choices.values():
                if any(isinstance(a, argparse._SubParsersAction) for a in command._actions):
                    _add_verbosity(command)
                    continue
                group = command.add_mutually_exclusive_group()
                group.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=progress.QUIET,
                                   default=progress.NORMAL, help="no progress and no notices, only the result and errors")
                group.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=progress.VERBOSE,
                                   help="one line per stage on stderr, with its time")


def _add_simulate(sub: Any) -> None:
    from fg_rfid.sim import PATHS, SCENARIOS

    p = sub.add_parser("simulate", help="write a simulated recording", description="Write a simulated recording (seeded: the same seed gives the same file).")
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")
    for kind in ("handheld", "fixed"):
        k = kinds.add_parser(kind, help=f"a {kind} recording")
        if kind == "handheld":
            k.add_argument("--scenario", required=True, choices=SCENARIOS, help="paper 1's experiments or random")
            k.add_argument("--tag-height-offset", type=float, default=0.0, metavar="M", help="tag height minus antenna height")
            k.add_argument("--radius", type=float, default=None, metavar="M", help="the user's sweep radius (default: drawn in 0.35-0.6 m)")
        else:
            k.add_argument("--path", required=True, choices=PATHS, help="paper 2's paths or a museum visitor (human)")
            k.add_argument("--arrangement", default="D", choices=("A", "B", "C", "D"), help="antenna arrangement of paper 2, Fig. 8")
            k.add_argument("--duration", type=float, default=None, metavar="S", help="length of the walk in seconds")
            k.add_argument("--reference-tags", type=int, default=0, metavar="N", help="static tags at known places for calibration")
            k.add_argument("--random-offsets", action="store_true", help="uncalibrated per-antenna, per-frequency phase offsets")
            k.add_argument("--dropouts-per-min", type=float, default=0.0, metavar="RATE", help="intervals without reads (body blocking)")
        k.add_argument("--seed", type=int, required=True)
        k.add_argument("--out", required=True, help="the .mcap file to write")
        k.add_argument("--wrap", choices=("2pi", "pi"), default="2pi", help="the reader's phase wrap")
        k.add_argument("--channel-plan", choices=("fixed", "etsi", "fcc"), default="fixed", help="fixed 866.9 MHz, ETSI (4 channels) or FCC hopping (50)")
        k.add_argument("--phase-noise", type=float, default=0.1, metavar="RAD", help="phase noise standard deviation")
        k.add_argument("--scatterers", type=int, default=None, metavar="N", help="point scatterers (multipath); default the scenario's own")
        k.add_argument("--random-pi", action="store_true", help="the reader adds pi to the phase at random")
        k.add_argument("--second-tag", action="store_true", help="a second tag is read too")
        k.add_argument("--json", action="store_true", help="print one JSON document")
        k.set_defaults(func=_cmd_simulate)
    k = kinds.add_parser("museum", help="visitors with tags in the rooms of several readers (Gen2 inventory)")
    k.add_argument("--visitors", type=int, required=True, metavar="N", help="visitors, each carrying a tag")
    k.add_argument("--seed", type=int, required=True)
    k.add_argument("--out", required=True, help="the .mcap file to write (one clock: the installation's)")
    k.add_argument("--duration", type=_positive_float, default=None, metavar="S", help="length in seconds (default 60)")
    k.add_argument("--readers", type=int, default=2, metavar="R", help="readers, one per room of the hall, two antenna pairs each (default 2)")
    k.add_argument("--channel-plan", choices=("fixed", "etsi", "fcc"), default="fixed", help="fixed 866.9 MHz, ETSI (4 channels) or FCC hopping (50); each reader hops on its own")
    k.add_argument("--scatterers", type=int, default=0, metavar="N", help="point scatterers (multipath) in and around the hall")
    k.add_argument("--reference-tags", type=int, default=0, metavar="K", help="static tags at known places beside the doorways")
    k.add_argument("--random-offsets", action="store_true", help="uncalibrated per-antenna, per-channel phase offsets")
    k.add_argument("--dropouts-per-min", type=float, default=3.0, metavar="RATE", help="rate of a visitor's own body hiding its tag from one pair for 1.5-4 s (default 3)")
    k.add_argument("--no-crowd-blocking", action="store_true", help="other visitors never block a line of sight")
    k.add_argument("--reader-logs", default=None, metavar="DIR", help="also write each reader's raw log (sllurp JSON lines, its own clock, host times) into DIR")
    k.add_argument("--json", action="store_true", help="print one JSON document")
    k.set_defaults(func=_cmd_simulate)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    progress.set_verbosity(args.verbosity)
    func: Callable[[argparse.Namespace], int | None] = args.func
    try:
        return int(func(args) or 0)
    except FgRfidError as exc:
        if os.environ.get("FG_RFID_DEBUG"):
            raise
        print(f"fg-rfid {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"fg-rfid {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # noqa: BLE001 - the contract promises no traceback, ever
        if os.environ.get("FG_RFID_DEBUG"):
            raise
        print(
            f"fg-rfid {args.command}: internal error: {type(exc).__name__}: {exc} "
            "(rerun with FG_RFID_DEBUG=1 for a traceback, and please report it)",
            file=sys.stderr,
        )
        return EXIT_INTERNAL_ERROR


if __name__ == "__main__":
    sys.exit(main())
