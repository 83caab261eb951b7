"""Locating static tags read by antennas that move on a known trajectory (rail, robot, tracker).

- ``options``: :class:`KnownTrajectoryOptions`, the noise levels;
- ``track``: each read's antenna position and boresight, one antenna or several on a platform;
- ``looks``: the reads grouped for the graph (pi-ambiguous phase scaled to 2 pi);
- ``coherence``: seeds from phase coherence (over the area, or in the antenna's beam);
- ``graph``: the factor graph, its noise estimation, :func:`fit_known_trajectory`;
- ``mirror``: the two sides of a straight pass;
- ``rssi_height``: the tag's height from the RSSI of antennas at several heights, beside the phase;
- ``locate``: one tag or every tag of a recording;
- ``platform``: merging the recordings of one platform's antennas into one.
"""

from fg_rfid.known_trajectory.graph import KnownTrajectoryFit, fit_known_trajectory
from fg_rfid.known_trajectory.locate import AllTagsResult, TagTarget, locate_all_tags, locate_known_trajectory
from fg_rfid.known_trajectory.options import KnownTrajectoryOptions, NoiseLevels, RobustKernel

__all__ = [
    "AllTagsResult",
    "KnownTrajectoryFit",
    "KnownTrajectoryOptions",
    "NoiseLevels",
    "RobustKernel",
    "TagTarget",
    "fit_known_trajectory",
    "locate_all_tags",
    "locate_known_trajectory",
]
