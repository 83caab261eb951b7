"""Settings of the known-trajectory estimator and the noise levels it estimates."""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from fg_rfid.known_trajectory.rssi_height import RssiHeightModel

#: Smallest per-cell phase sigma (radians): Impinj phase is quantised to 2 pi / 4096.
MIN_CELL_SIGMA_RAD = 1e-3


class RobustKernel(str, Enum):
    """The m-estimator applied to each look."""

    HUBER = "huber"
    CAUCHY = "cauchy"
    NONE = "none"


@dataclass(frozen=True)
class KnownTrajectoryOptions:
    """Settings of the known-trajectory estimator; the defaults serve every recording.

    The multipath defaults were chosen once on the AdaRF rail files: the multipath length
    matches the correlation of the phase error along the rail (0.95 between stops 2 cm apart).
    The beam and RSSI settings matter only where ``/device/pose`` carries the boresight (the
    robot recordings); ``comparisons/known_trajectory_robot.py`` chooses them on one drive and
    reports on the other.

    Attributes:
        multipath: model the multipath phase as a Gauss-Markov process along the path.
        multipath_length_m: its correlation length along the path.
        knot_spacing_m: spacing of the multipath states, and so of looks and cells, along the path.
        robust: the m-estimator on each look.
        robust_quantile: a look whose chi-square exceeds this quantile (of a chi-square with as
            many degrees of freedom as the look has cells) is downweighted.
        noise_iterations: re-estimations of the noise after the first solve.
        n_starts: coherence peaks refined by Levenberg-Marquardt.
        grid_step_m: coherence grid step; default a sixteenth of the shortest wavelength.
        area: ``{"x_min", "x_max", "y_min", "y_max"}`` overriding the setup's.
        tag_z_m: the tag's height; default the antenna's mean height.
        free_z: estimate the height too (a Point3 tag) against a prior of ``z_prior_sigma_m``
            around ``tag_z_m``; ``None`` does so when the antennas' heights span at least
            ``min_height_span_m`` (several antennas at different heights make it observable).
        z_prior_sigma_m: see ``free_z``.
        min_height_span_m: see ``free_z``.
        initial_cell_sigma_rad: ``sigma_cell`` before it is estimated.
        initial_multipath_rad: the multipath standard deviation before it is estimated.
        start_iterations: Levenberg-Marquardt iterations from each start.
        max_iterations: Levenberg-Marquardt iterations of each later solve.
        rssi_window_db: with a boresight, reads more than this below the strongest read of
            their antenna port are dropped before anything else: far from the beam, what
            the reader hears of a tag is mostly multipath.
        beam_half_width_deg: with a boresight, reads taken with the tag more than this off the
            antenna's boresight are dropped once a seed says where the tag is, and the seed
            search weighs reads by a cosine beam of this half width.
        search_range_m: distances along the strongest reads' boresight the seed search covers.
        search_along_m: half width of the seed search across the boresight.
        search_height_step_m: height step of the seed search where the height is estimated
            (the solver refines it).
        back_gain_db: the beam's gain behind the antenna, relative to boresight, used to weigh
            the two sides of a straight pass (``fg_rfid.known_trajectory.mirror``).
        ambiguous_probability: a side whose probability exceeds this is reported as a second
            place that explains the reads (``"ambiguous": true``), and the sigma covers both.
        systematic_sigma_m: a position error the phase residuals cannot show (the antenna
            offsets on the platform, the trajectory's own error, the tag's placement), added to
            the covariance in every axis; ``comparisons/known_trajectory_robot.py`` calibrates
            it on one drive and reports its coverage on the other.
        height_systematic_sigma_m: the same in the height, where the height is estimated
            (the phase's height is worse than its horizontal position: see
            ``fg_rfid.known_trajectory.rssi_height``); ``None`` takes ``systematic_sigma_m``.
        rssi_height: a platform's calibrated RSSI against elevation
            (``fg_rfid.known_trajectory.rssi_height.calibrate``): where the height is
            estimated and the poses carry the boresight, the phase's height is combined with
            the RSSI's (``fuse_height``); ``None`` uses the phase alone.
    """

    multipath: bool = True
    multipath_length_m: float = 0.4
    knot_spacing_m: float = 0.02
    robust: RobustKernel = RobustKernel.HUBER
    robust_quantile: float = 0.95
    noise_iterations: int = 2
    n_starts: int = 3
    grid_step_m: float | None = None
    area: dict[str, float] | None = None
    tag_z_m: float | None = None
    free_z: bool | None = None
    z_prior_sigma_m: float = 0.5
    min_height_span_m: float = 0.2
    initial_cell_sigma_rad: float = 0.1
    initial_multipath_rad: float = 1.0
    start_iterations: int = 10
    max_iterations: int = 100
    rssi_window_db: float = 10.0
    beam_half_width_deg: float = 70.0
    search_range_m: tuple[float, float] = (0.3, 2.0)
    search_along_m: float = 0.6
    search_height_step_m: float = 0.25
    back_gain_db: float = -15.0
    ambiguous_probability: float = 0.05
    systematic_sigma_m: float = 0.0
    height_systematic_sigma_m: float | None = None
    rssi_height: RssiHeightModel | None = None


@dataclass(frozen=True)
class NoiseLevels:
    """The phase noise of the model, in radians."""

    cell_rad: float  # error shared by the reads of one cell (long-run, see cell_correlation)
    read_rad: float  # noise of each read about its cell
    multipath_rad: float  # standard deviation of the multipath process
    cell_correlation: float = 0.0  # lag-one correlation of a channel's cell errors along the path
