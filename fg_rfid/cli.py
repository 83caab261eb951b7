"""The ``fg-rfid`` command line (CONTRACT.md section 3).

Argument parsing and printing only: each subcommand calls one library function that a user can
call from Python too. Errors a user can cause print one line on stderr and exit with status 2;
set ``FG_RFID_DEBUG=1`` to see a traceback instead.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from fg_rfid.errors import FgRfidError

EXIT_USER_ERROR = 2
EXIT_INTERNAL_ERROR = 70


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
        print(f"    {topic:<22} {n:>9} messages")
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

    common = {
        "phase_wrap_rad": _wrap(args.wrap),
        "channel_plan": args.channel_plan,
        "phase_noise_rad": args.phase_noise,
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


# -- parser -----------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """An argument parser whose usage errors are one line on stderr, like every other error."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="fg-rfid",
        description="Find and track UHF RFID tags from the phase of the reader's signal.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="summarise a recording", description="Summarise a recording: mode, duration, topics, EPCs, frequencies, antennas.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_info)

    _add_simulate(sub)
    return parser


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


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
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
