"""A reference tag with multipath of its own does not bias the track when other reference
tags are read: the calibration outweighs it (``PhaseOffsetCalibration.tag_bias``)."""

import numpy as np

from fg_rfid.recording import READS
from fg_rfid.recording.types import TagReads
from fg_rfid.signal import wrap_phase
from fg_rfid.sim.fixed import simulate_fixed
from tests.fixed.synthetic import track_simulation


def _mean_error(sim, reads: TagReads) -> float:
    return float(np.mean(track_simulation(sim, reads)[2]))


def test_a_reference_tag_with_multipath_does_not_bias_the_track():
    sim = simulate_fixed("random", 2, duration_s=10.0, random_offsets=True, reference_tags=3, channel_plan="etsi")
    reads = TagReads.from_messages(sim.messages[READS])
    shelf = sorted(sim.truth.reference_tags)[0].lower()
    epc = np.char.lower(reads.epc.astype(str))
    # the first reference tag sits by a shelf: its phase bent by 0.6-1.2 rad, a constant per channel
    rng = np.random.default_rng(5)
    bend = {key: float(rng.choice((-1, 1)) * rng.uniform(0.6, 1.2)) for key in sim.truth.offsets_rad}
    mine = epc == shelf
    bent = np.array([bend[(int(p), float(f))] for p, f in zip(reads.antenna[mine], reads.frequency_hz[mine])])
    phase = reads.phase_rad.copy()
    phase[mine] = wrap_phase(phase[mine] + bent)
    bent_reads = TagReads(t_ns=reads.t_ns, epc=reads.epc, antenna=reads.antenna, phase_rad=phase,
                          frequency_hz=reads.frequency_hz, rssi_dbm=reads.rssi_dbm, doppler_hz=reads.doppler_hz)
    clean = _mean_error(sim, reads)
    with_shelf = _mean_error(sim, bent_reads)
    # the shelf's tag alone calibrates the offsets wrong by its bend
    alone = bent_reads.select((epc == shelf) | ~np.isin(epc, [e.lower() for e in sim.truth.reference_tags]))
    only_shelf = _mean_error(sim, alone)
    assert clean < 0.1
    assert with_shelf < clean + 0.05
    assert only_shelf > with_shelf + 0.1
