"""PhaseOffsetCalibration: per-antenna, per-carrier offsets from static reference tags."""

import numpy as np

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wavelength_m, wrap_to_pi
from fg_rfid.sim.fixed import simulate_fixed


def test_reference_tags_recover_injected_offsets():
    sim = simulate_fixed("straight", 4, duration_s=8.0, random_offsets=True, reference_tags=2, channel_plan="etsi")
    reads = TagReads.from_messages(sim.messages[READS])
    calibration = PhaseOffsetCalibration(sim.setup.reference_tags, sim.truth.geometry.antennas)
    calibration.add(reads)
    found = calibration.offsets()
    assert found, "the reference tags were read on no channel"
    for (port, f), offset in found.items():
        assert abs(wrap_to_pi(offset - sim.truth.offsets_rad[(port, f)])) < 0.1
    # without reference tags the offsets are taken as calibrated
    assert PhaseOffsetCalibration(None, sim.truth.geometry.antennas).offset(1, 866.9e6) == 0.0


def _reference_reads(tags, antennas, offsets, bias, rng, per_channel=40):
    """Reads of static reference tags: ``4 pi d / lambda`` plus the channel's offset, the tag's
    own multipath bias on the channel and 0.1 rad of noise."""
    rows = []
    for epc, xyz in tags.items():
        for (port, f), offset in offsets.items():
            d = np.linalg.norm(np.asarray(xyz) - np.asarray(antennas[port]))
            phase = 4 * np.pi * d / wavelength_m(f) + offset + bias.get((epc, port, f), 0.0)
            rows += [(epc, port, f, p) for p in phase + rng.normal(0.0, 0.1, per_channel)]
    n = len(rows)
    return TagReads(
        t_ns=np.arange(n, dtype=np.int64) * 1000, epc=np.array([r[0] for r in rows]),
        antenna=np.array([r[1] for r in rows], dtype=np.int64),
        phase_rad=np.mod(np.array([r[3] for r in rows]), 2 * np.pi),
        frequency_hz=np.array([r[2] for r in rows], dtype=float), rssi_dbm=np.full(n, np.nan),
        doppler_hz=np.full(n, np.nan),
    )


def test_a_reference_tag_with_its_own_multipath_is_outweighed():
    rng = np.random.default_rng(3)
    antennas = {1: (0.0, 0.0, 1.5), 2: (0.15, 0.0, 1.5), 3: (0.0, 3.0, 1.1), 4: (0.0, 3.15, 1.1)}
    carriers = (865.7e6, 866.3e6, 866.9e6, 867.5e6)
    offsets = {(p, f): float(rng.uniform(0, 2 * np.pi)) for p in antennas for f in carriers}
    tags = {"aa01": (1.0, 1.0, 1.0), "aa02": (2.5, 0.5, 1.2), "aa03": (3.0, 2.5, 0.8)}
    # the first tag sits by a shelf: a constant bend of its phase of 0.6-1.2 rad per channel
    bias = {("aa01", p, f): float(rng.choice((-1, 1)) * rng.uniform(0.6, 1.2)) for p, f in offsets}
    calibration = PhaseOffsetCalibration([{"epc": e, "x": x, "y": y, "z": z} for e, (x, y, z) in tags.items()],
                                         antennas)
    calibration.add(_reference_reads(tags, antennas, offsets, bias, rng))
    scale = calibration.tag_bias()
    assert scale["aa01"] > 0.5 and max(scale["aa02"], scale["aa03"]) < 0.5 * scale["aa01"]
    errors = np.array([wrap_to_pi(calibration.offset(p, f) - o) for (p, f), o in offsets.items()])
    # an equal-weight mean of the three tags would be off by a third of the bias (0.2-0.4 rad)
    assert np.abs(errors).max() < 0.12
    assert all(calibration.offset_sigma(p, f) < 0.2 for p, f in offsets)
    # one tag alone: nothing shows its bias, and its estimate is taken as it is
    alone = PhaseOffsetCalibration([{"epc": "aa01", "x": 1.0, "y": 1.0, "z": 1.0}], antennas)
    alone.add(_reference_reads({"aa01": tags["aa01"]}, antennas, offsets, bias, rng))
    assert alone.tag_bias() == {"aa01": 0.0}
    p, f = next(iter(offsets))
    assert abs(wrap_to_pi(alone.offset(p, f) - offsets[(p, f)] - bias[("aa01", p, f)])) < 0.1
