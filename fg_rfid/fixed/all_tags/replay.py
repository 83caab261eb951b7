"""A recording replayed as a live stream: its reads, at their own pace or faster."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np

from fg_rfid.errors import EstimationError
from fg_rfid.recording import Recording
from fg_rfid.recording.types import TagReads

#: Reads are handed out in stretches of this much recording time (a live reader's reports
#: come about as often).
STEP_S = 0.1
#: Reads decoded at a time while replaying.
CHUNK_READS = 1024


def replay(recording: Recording, *, speed: float = 1.0, clock: Callable[[], float] = time.monotonic,
           sleep: Callable[[float], None] = time.sleep) -> Iterator[TagReads]:
    """Yields the recording's reads (every EPC) in stretches of ``STEP_S``, each when the
    recording's clock, run ``speed`` times faster than recorded from the first read, reaches
    its last read.

    Raises:
        EstimationError: ``speed`` is not positive.
        RecordingError: a message breaks the contract.
    """
    if not speed > 0:
        raise EstimationError(f"speed must be positive, not {speed!r}")
    step_ns = int(round(STEP_S * 1e9))
    start_wall: float | None = None
    start_ns = 0
    for chunk in recording.read_chunks(chunk_size=CHUNK_READS):
        if start_wall is None:
            start_wall, start_ns = clock(), int(chunk.t_ns[0])
        bins = (chunk.t_ns - start_ns) // step_ns
        cuts = np.flatnonzero(np.diff(bins)) + 1
        for lo, hi in zip(np.r_[0, cuts].tolist(), np.r_[cuts, bins.size].tolist()):
            part = chunk.select(slice(lo, hi))
            wait = start_wall + (int(part.t_ns[-1]) - start_ns) * 1e-9 / speed - clock()
            if wait > 0:
                sleep(wait)
            yield part
