"""A scripted handheld session (arrays as a recording holds them, and the truth), shared by the
handheld tests."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fg_rfid.recording.schemas import COMMAND, READS, YAW
from fg_rfid.recording.types import Commands, TagReads, YawSamples
from fg_rfid.signal import TWO_PI, wavelength_m, wrap_phase

EPC = "e2801160600002054cc2aa01"
F0 = 866.9e6
LAM = float(wavelength_m(F0))


@dataclass
class Synthetic:
    """A scripted handheld session: arrays as a recording would hold them, plus the truth."""

    reads: TagReads
    yaw: YawSamples
    commands: Commands
    user_xy: list[np.ndarray]  # user position at every SCAN (world)
    user_heading: list[float]  # user facing direction at every SCAN (world, from +x)
    target_xy: np.ndarray


def synthetic_handheld(
    target_xy=(0.0, 4.0),
    turns_deg=(0.0,),
    steps_m=(0.0,),
    radius_m=0.5,
    sweep_deg=45.0,
    rate_hz=60.0,
    wrap=TWO_PI,
    frequencies_hz=(F0,),
    phase_sigma=0.0,
    yaw_sigma_deg=0.0,
    yaw_offset=1.0,
    seed=0,
) -> Synthetic:
    """A user at the origin facing +y runs SCAN, TURN, MOVE per entry of ``turns_deg`` and
    ``steps_m``, then a final SCAN. Phase follows the contract's model with one offset per
    frequency; the reader hops frequency every ``1 / len(frequencies_hz)`` of a segment."""
    rng = np.random.default_rng(seed)
    target = np.asarray(target_xy, dtype=float)
    offsets = {f: rng.uniform(0, TWO_PI) for f in frequencies_hz}
    pos, heading, t = np.zeros(2), np.pi / 2, 0.0
    rows: list[tuple[float, float, float, float]] = []  # t, phase, freq, yaw (device)
    yaw_rows: list[tuple[float, float]] = []
    cmds: list[tuple[float, str, str]] = []
    users, headings = [], []

    def emit(times, dev_xy, dev_yaw):
        n = times.size
        freq = np.asarray(frequencies_hz)[np.minimum((np.arange(n) * len(frequencies_hz)) // n, len(frequencies_hz) - 1)]
        d = np.linalg.norm(dev_xy - target, axis=1)
        phase = 4 * np.pi * d / wavelength_m(freq) + np.array([offsets[f] for f in freq]) + rng.normal(0, phase_sigma, n)
        for ti, ph, fi, yi in zip(times, phase, freq, dev_yaw):
            rows.append((ti, ph, fi, yi))
            yaw_rows.append((ti, yi + rng.normal(0, np.radians(yaw_sigma_deg))))

    def scan():
        nonlocal t
        users.append(pos.copy())
        headings.append(heading)
        s = np.radians(sweep_deg)
        dur = 4.0
        times = t + np.arange(0, dur, 1 / rate_hz)
        u = (times - t) / dur
        rot = np.where(u < 0.25, 4 * u * s, np.where(u < 0.75, s - 4 * (u - 0.25) * s, -s + 4 * (u - 0.75) * s))
        ang = heading + rot
        dev = pos + radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        cmds.append((t, "SCAN", "start"))
        emit(times, dev, ang)
        t += dur
        cmds.append((t, "SCAN", "end"))
        t += 0.5

    for turn, step in zip(turns_deg, steps_m):
        scan()
        dur = 1.0
        times = t + np.arange(0, dur, 1 / rate_hz)
        ang = heading + np.radians(turn) * (times - t) / dur
        cmds.append((t, "TURN", "start"))
        emit(times, pos + radius_m * np.stack([np.cos(ang), np.sin(ang)], axis=1), ang)
        t += dur
        heading += np.radians(turn)
        cmds.append((t, "TURN", "end"))
        t += 0.5
        times = t + np.arange(0, dur + 1e-9, 1 / rate_hz)
        v = np.array([np.cos(heading), np.sin(heading)])
        walk = pos + np.outer((times - t) / dur * step, v)
        cmds.append((t, "MOVE", "start"))
        emit(times, walk + radius_m * v, np.full(times.size, heading))
        t += dur
        pos = pos + step * v
        cmds.append((t, "MOVE", "end"))
        t += 0.5
    scan()

    arr = np.array(rows)
    n = arr.shape[0]
    reads = TagReads(
        t_ns=np.round(arr[:, 0] * 1e9).astype(np.int64), epc=np.full(n, EPC), antenna=np.ones(n, dtype=np.int64),
        phase_rad=wrap_phase(arr[:, 1], wrap), frequency_hz=arr[:, 2], rssi_dbm=np.full(n, -60.0),
        doppler_hz=np.full(n, np.nan),
    )
    ya = np.array(yaw_rows)
    yaw = YawSamples(t_ns=np.round(ya[:, 0] * 1e9).astype(np.int64), yaw_rad=np.mod(ya[:, 1] + yaw_offset, TWO_PI))
    commands = Commands(
        t_ns=np.array([round(c[0] * 1e9) for c in cmds], dtype=np.int64),
        command=np.array([c[1] for c in cmds]), event=np.array([c[2] for c in cmds]),
    )
    return Synthetic(reads, yaw, commands, users, headings, target)


def synthetic_messages(syn: Synthetic) -> dict[str, list[dict]]:
    """The synthetic session as a recording's messages, topic by topic."""
    return {
        READS: syn.reads.to_messages(),
        YAW: [{"t_ns": int(t), "yaw_rad": float(y)} for t, y in zip(syn.yaw.t_ns, syn.yaw.yaw_rad)],
        COMMAND: [{"t_ns": int(t), "command": str(c), "event": str(e)}
                  for t, c, e in zip(syn.commands.t_ns, syn.commands.command, syn.commands.event)],
    }


def write_synthetic(path, syn: Synthetic, wrap=TWO_PI):
    """Writes a synthetic session as a handheld recording."""
    from fg_rfid.recording import Setup, write_recording

    write_recording(path, Setup(mode="handheld", phase_wrap_rad=wrap, target_epc=EPC), synthetic_messages(syn))
    return path
