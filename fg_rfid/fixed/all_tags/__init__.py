"""Every tag at once: one tracker per tag, on this process, a process pool or Ray (issue 16).

A museum's readers read every visitor's tag; ``fg-rfid track FILE --all-tags`` and the
streaming :class:`Fleet` follow them all:

1. the reads are split by EPC in one streaming pass, in time slices of one tracker state
   (``fg_rfid.recording.reader.EpcSplitter``): bounded memory, and slices that do not depend
   on how the stream was chunked;
2. the driver routes the slices (:mod:`.routing`): a tag's tracker is born at its first read,
   gets its own reads and the phase offsets the reference tags calibrate (once, in the
   driver, for every tracker), and retires after ``RETIRE_AFTER_S`` without a read, freeing its memory; a tag read again
   later starts its next track (``"track": 0, 1, ...`` per EPC);
3. an engine (:mod:`.engines`: ``inline``, ``local`` process pool, ``ray`` actors) carries
   each slice to the worker holding the tag's tracker (a stable hash of the EPC), where a
   :class:`~.trackers.TrackerGroup` pushes it (:mod:`.trackers`: the factor graph per tag,
   ``fg_rfid.fixed.factor_graph.FactorGraphTracker``, or the published pipeline, ``nn-kf``).

Since the router alone shapes each tag's input, the tracks are identical on every engine and
for any number of workers. Where the time goes, and what a site of 5,000 tags needs:
``python -m comparisons.museum`` (the committed run, ``--quick``: ``comparisons/results/museum-quick/README.md``).
"""

from fg_rfid.fixed.all_tags.engines import ENGINES, LIBRARY_ENGINES
from fg_rfid.fixed.all_tags.fleet import Fleet
from fg_rfid.fixed.all_tags.offline import AllTagsTrackResult, track_all_tags
from fg_rfid.fixed.all_tags.routing import CALIBRATION_EVERY_S, RETIRE_AFTER_S
from fg_rfid.fixed.all_tags.trackers import TagPoint, TagTrack

__all__ = [
    "ENGINES",
    "LIBRARY_ENGINES",
    "CALIBRATION_EVERY_S",
    "RETIRE_AFTER_S",
    "AllTagsTrackResult",
    "Fleet",
    "TagPoint",
    "TagTrack",
    "track_all_tags",
]
