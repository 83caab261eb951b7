"""The ``fg-rfid`` command line (CONTRACT.md section 3).

Argument parsing and printing only: each subcommand calls one library function that a user can
call from Python too. Errors a user can cause print one line on stderr and exit with status 2;
set ``FG_RFID_DEBUG=1`` to see a traceback instead.
"""

from __future__ import annotations

import argparse
import json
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


# -- parser -----------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fg-rfid",
        description="Find and track UHF RFID tags from the phase of the reader's signal.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("info", help="summarise a recording", description="Summarise a recording: mode, duration, topics, EPCs, frequencies, antennas.")
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="print one JSON document")
    p.set_defaults(func=_cmd_info)
    return parser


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
