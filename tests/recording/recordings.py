"""Small recordings the recording tests write."""

import math

import numpy as np

from fg_rfid.recording import COMMAND, READS, YAW, Setup, write_recording


def sample_reads(n=50, epc="e200aa", t0=1_000, dt=10_000_000, wrap=2 * math.pi):
    """``n`` reads of one tag on two antennas, some without RSSI or Doppler."""
    rng = np.random.default_rng(0)
    return [
        {
            "t_ns": t0 + i * dt,
            "epc": epc,
            "antenna": 1 + i % 2,
            "phase_rad": float(rng.uniform(0, wrap)),
            "frequency_hz": 866.9e6,
            "rssi_dbm": -55.5 if i % 3 else None,
            "doppler_hz": 1.25 if i % 2 else None,
        }
        for i in range(n)
    ]


def handheld(tmp_path, reads=None, setup=None, extra_topics=None, name="h.mcap"):
    """A handheld recording of ``reads`` (default :func:`sample_reads`) with yaw and one SCAN."""
    path = tmp_path / name
    topics = {
        READS: sample_reads() if reads is None else reads,
        YAW: [{"t_ns": 1_000 + i * 5_000_000, "yaw_rad": 0.01 * i} for i in range(100)],
        COMMAND: [
            {"t_ns": 1_000, "command": "SCAN", "event": "start"},
            {"t_ns": 400_000_000, "command": "SCAN", "event": "end"},
        ],
    }
    topics.update(extra_topics or {})
    write_recording(path, setup or Setup(mode="handheld", target_epc="e200aa"), topics)
    return path
