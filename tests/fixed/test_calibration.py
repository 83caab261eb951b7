"""PhaseOffsetCalibration: per-antenna, per-carrier offsets from static reference tags."""

from fg_rfid.fixed.calibration import PhaseOffsetCalibration
from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wrap_to_pi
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
