"""Recordings shared by the fixed-antenna tests."""

import pytest

from tests.fixed.synthetic import cycling_reads, far_walk, write_recording


@pytest.fixture(scope="package")
def recording_with_gap(tmp_path_factory):
    """16 s of a synthetic walk (EPC E1) in which antenna 3 misses the tag for 3 s: ``(path, reads)``."""
    reads = cycling_reads(far_walk, 16.0, rate_hz=120.0, noise=0.05, dwell_s=0.03, seed=6)
    # antenna 3 misses the tag for 3 s: no alignment there, the filter predicts
    silent = (reads.antenna == 3) & (reads.t_s > 6.0) & (reads.t_s < 9.0)
    reads = reads.select(~silent)
    path = tmp_path_factory.mktemp("nnkf") / "gap.mcap"
    write_recording(path, reads, simulated=True)
    return path, reads
