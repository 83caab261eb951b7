"""The EPC split: one streaming pass, every read once, slices that do not depend on the chunks."""

import numpy as np
import pytest

from fg_rfid.errors import RecordingError
from fg_rfid.recording import READS, Setup, TagReads, write_recording
from fg_rfid.recording.reader import EpcSplitter, open_recording

SLICE_NS = 100_000_000
EPCS = ["E2A1", "e2a1", "E2B2", "E2C3", "E2DD"]  # the first two are one tag, spelt two ways


def many_reads(n=3000, seed=0):
    """``n`` reads of four tags (one spelt in two cases) over about 30 s, in time order."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(1_700_000_000_000_000_000, 1_700_000_030_000_000_000, n))
    epc = rng.choice(EPCS, n)
    return TagReads(t_ns=t.astype(np.int64), epc=epc.astype(str), antenna=rng.integers(1, 5, n).astype(np.int64),
                    phase_rad=rng.uniform(0, 6.28, n), frequency_hz=np.full(n, 866.9e6),
                    rssi_dbm=np.full(n, -60.0), doppler_hz=np.full(n, np.nan))


def split(reads, chunk_sizes):
    splitter = EpcSplitter(SLICE_NS)
    slices, held, start = [], [], 0
    for size in chunk_sizes:
        slices += splitter.push(reads.select(slice(start, start + size)))
        held.append(splitter.held)
        start += size
    slices += splitter.flush()
    return slices, held


def flat(slices):
    return [(s.start_ns, epc, r.t_ns.tolist(), r.phase_rad.tolist()) for s in slices for epc, r in s.reads.items()]


def test_every_read_once_in_its_slice_and_tag():
    reads = many_reads()
    slices, _ = split(reads, [len(reads)])
    seen = []
    for s in slices:
        assert s.start_ns % SLICE_NS == 0
        for epc, r in s.reads.items():
            assert np.all((r.t_ns >= s.start_ns) & (r.t_ns < s.start_ns + SLICE_NS))
            assert np.all(np.diff(r.t_ns) >= 0)
            assert set(np.char.lower(r.epc.astype(str))) == {epc.lower()}
            seen += list(zip(r.t_ns.tolist(), r.phase_rad.tolist()))
    assert sorted(seen) == sorted(zip(reads.t_ns.tolist(), reads.phase_rad.tolist()))
    assert [s.start_ns for s in slices] == sorted({s.start_ns for s in slices})
    # one tag whatever the case of its EPC, named as it was first read
    names = {e for s in slices for e in s.reads}
    assert len(names) == 4
    first = next(str(e) for e in reads.epc if e.lower() == "e2a1")
    assert first in names


@pytest.mark.parametrize("sizes", [[1] * 50 + [2950], [7] * 428 + [4], [1000, 1, 1999]])
def test_slices_do_not_depend_on_the_chunks(sizes):
    reads = many_reads()
    whole, _ = split(reads, [len(reads)])
    chunked, held = split(reads, sizes)
    assert flat(chunked) == flat(whole)
    # the splitter holds at most the open slice: the reads of one slice at most
    most = max(sum(len(r) for r in s.reads.values()) for s in whole)
    assert max(held) <= most


def test_reads_out_of_time_order_are_refused():
    reads = many_reads(100)
    splitter = EpcSplitter(SLICE_NS)
    splitter.push(reads.select(slice(50, 100)))
    with pytest.raises(RecordingError, match="time order"):
        splitter.push(reads.select(slice(0, 50)))
    with pytest.raises(RecordingError, match="positive"):
        EpcSplitter(0)


def test_recording_split_in_one_pass_with_small_chunks(tmp_path):
    reads = many_reads(800, seed=3)
    path = tmp_path / "many.mcap"
    write_recording(path, Setup(mode="fixed"), {READS: reads.to_messages()})
    rec = open_recording(path)
    small = list(rec.epc_slices(SLICE_NS, chunk_size=16))
    large = list(rec.epc_slices(SLICE_NS))
    assert flat(small) == flat(large)
    assert sum(len(s) for s in small) == len(reads)
    counts = {}
    for s in small:
        for epc, r in s.reads.items():
            counts[epc.lower()] = counts.get(epc.lower(), 0) + len(r)
    expected = {e.lower(): int(n) for e, n in zip(*np.unique(np.char.lower(reads.epc.astype(str)), return_counts=True))}
    assert counts == expected
    # the split does not keep the reads: the per-recording cache of reads() stays empty
    assert rec._reads is None
