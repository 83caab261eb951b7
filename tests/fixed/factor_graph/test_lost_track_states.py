"""A lost track's states that the next track's updates carry out of the area are reported as they
were when it was lost: they stay in the fixed-lag window until they leave it, with nothing of their
tag left to hold them."""

import numpy as np

from fg_rfid.fixed.all_tags import Fleet
from fg_rfid.recording import open_recording
from fg_rfid.sim import simulate_museum


def test_a_lost_track_streamed_in_slices_stays_where_it_was_lost(tmp_path):
    # 50 visitors on 4 readers, realistic: this visitor's first track is lost after 6 s while
    # reads arrive a few a second per antenna; its early states used to run to -90 m as the
    # next track moved the offsets they share
    path = tmp_path / "museum.mcap"
    simulate_museum(50, 1001, path, duration_s=12.0, readers=4, reference_tags=3, channel_plan="etsi",
                    scatterers=2, random_offsets=True)
    rec = open_recording(path)
    reads = rec.reads()
    epcs = np.char.lower(reads.epc.astype(str))
    references = {str(t["epc"]).lower() for t in rec.setup.reference_tags}
    visitor = next(e for e in np.unique(epcs) if e.endswith("fcc5"))
    mine = reads.select((epcs == visitor) | np.isin(epcs, list(references)))
    with Fleet(rec.setup, live=False) as fleet:
        for start in range(0, len(mine), 200):
            fleet.push(mine.select(np.arange(start, min(start + 200, len(mine)))))
        fleet.flush()
        (track,) = [t for t in fleet.tracks() if t.epc.lower() == visitor]
    area = rec.setup.area
    xy = np.array([[p.x, p.y] for p in track.positions])
    assert len(xy) > 50
    # every reported position in the hall, give or take a metre (the early states of the lost
    # track reached (-92, -100) before)
    assert np.all((xy[:, 0] > area["x_min"] - 1.0) & (xy[:, 0] < area["x_max"] + 1.0)), xy[:, 0].min()
    assert np.all((xy[:, 1] > area["y_min"] - 1.0) & (xy[:, 1] < area["y_max"] + 1.0)), xy[:, 1].min()
