"""The handheld factor graph's noise model and solver settings (``HandheldGraphOptions``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HandheldGraphOptions:
    """The noise model and the solver's settings. The noise values are physical quantities of
    a COTS reader, an IMU and a person; none is tuned per scenario.

    Attributes:
        phase_sigma_rad: the reader's phase noise ([P1] section II-C: 0.1 rad).
        multipath_rad: rms phase error of multipath indoors (reflections some 10 dB below the
            direct path bend the round-trip phase by a few tenths of a radian).
        multipath_length_m: how far the device moves before the multipath error changes (about
            a quarter wavelength): reads closer together along the device's path share it, so
            each read's multipath variance is scaled by the reads within this length.
        imu_noise_deg: white noise of one IMU yaw sample; ``None`` measures it from the
            recording's yaw (second differences), which is what a deployed device would do.
        yaw_bandwidth_s: kernel width of the local-quadratic smoother of the IMU yaw.
        wobble_m: one-sigma wobble of the device's range during a SCAN or TURN: a hand held
            out at arm's length drifts by a couple of centimetres.
        walk_wobble_m: the same during a MOVE (sway of the body, a step profile that is not
            the assumed smooth start and stop), plus ``walk_wobble_frac`` of the step.
        wobble_knot_s: knot spacing of the wobble spline (tremor and sway are below ~2 Hz).
        radius_prior_m: mean and sigma of the arc radius (forearm plus device).
        radius_bounds_m: a sweep radius outside this range is not a person's arm (soft
            bounds, 2 cm sigma beyond them).
        radius_walk_m: change of the radius from one SCAN to the next (one sigma): a person
            holds the device out about the same way each time.
        turn_shift_m: how far a person drifts while turning on the spot or pausing.
        walk_speed_m_s: mean and sigma of the walking speed that gives a MOVE's length prior.
        walk_lateral_frac: sideways error of a step as a fraction of its length (walking a few
            degrees off the facing), plus ``turn_shift_m``.
        imu_wander_deg: the slow error of an orientation filter's yaw (magnetic disturbances,
            gyro integration): [P1]'s measured 2 deg, changing over seconds. It cancels in
            a rotation measured over a short time and adds up over a longer one, so it enters
            the heading change between two poses as ``2 s^2 (1 - exp(-dt / tau))`` and every
            segment's device headings as a slowly varying error (a spline per SCAN, an offset
            per TURN or MOVE) whose sweep out and back lets the phase see it.
        imu_wander_time_s: ``tau``, how long the wander takes to change.
        imu_wander_knot_s: knot spacing of a SCAN's heading-error spline.
        heading_drift_deg_per_sqrt_s: random walk of the IMU heading between two poses.
        residual_correlation_m: length of the kernel over the reads' device positions with
            which the reported covariance weighs the residuals' products
            (``uncertainty.sandwich_covariance``): how far the device moves before the
            multipath error it reads changes.
        robust_loss: ``huber``, ``cauchy`` or ``gaussian``, applied per read.
        wrap_residuals: wrap phase residuals into half a wrap either side, so that a read a
            whole wrap off (an unwrapping slip, multipath winding the phase round a deep fade)
            costs nothing. Off by default: over a long run (one channel for a whole SCAN) a
            geometry still off by a few centimetres aliases into a wrong minimum; the tracker's
            splits and the robust loss handle slips instead (measured on the Monte Carlo).
        robust_threshold: the robust loss's threshold in sigmas.
        rssi_sigma_db: the part of a SCAN's RSSI error (reads pointing at the tag, about the
            radar equation: 40 dB a decade of distance from an unknown level) that the reads'
            scatter cannot show: the tag's orientation and the user's body shift the level of a
            whole SCAN. The scatter's share is measured per SCAN. ``None`` ignores RSSI.
        rssi_beam_deg: reads within this angle of the device pointing at the tag give the
            SCAN's RSSI (inside the main lobe, the antenna gain is within a dB or two).
        rssi_level_prior_dbm: mean and sigma of the RSSI 1 m from a tag: the link budget of a
            30 dBm reader, a patch antenna and a passive tag's backscatter puts it near -40 dBm,
            give or take the tag's make and orientation.
        target_range_m: sigma of a weak prior on the target around the first SCAN's user: the
            reading range of passive UHF tags.
        range_hypotheses_m: the bank's target distances at the first SCAN, geometrically spaced
            over a passive tag's reading range (up to about 10 m).
        range_sigma_log: sigma of each hypothesis's log-normal range prior; about half the log
            of the spacing ratio, so the bank together is flat in log distance.
        max_hypotheses: the bank's size cap.
        prune_log_weight: a hypothesis this much less likely (log) than the best is dropped.
        merge_mahalanobis: hypotheses whose targets are closer than this many sigmas have
            converged together; the less likely one is dropped.
        report: ``mean`` reports the mixture's mean, ``mode`` the most likely hypothesis.
        min_run_reads: runs with fewer reads carry nothing but their own offset; skipped.
        estimate_height: estimate the tag's height relative to the device's plane (a Point3
            target whose third coordinate is the squared height, ``fg_rfid.factors.arc_phase``:
            only the height's size is observable, and the range is linear in its square). The
            reported distance stays the horizontal one. A tag on a shelf or the floor is often
            0.2-0.5 m off the device's height; a plane model reads the extra range as distance.
        height_squared_prior_m2: mean and sigma of the squared height's prior: centred on the
            device's own height, one sigma 0.1 m^2 (a height of about 0.3 m either way). Over
            several SCANs the arcs' curvature and the steps between them measure it. Measured
            on the stress cells (``comparisons.stress``, seeds 1-20, exp2a/exp2c): 0.25 m^2 cost
            the base cell 0.046 m median against the plane model's 0.033 m; 0.1 m^2 gives
            0.028 m there and 0.09 m with the tag 0.4 m above or below (plane model: 0.20 m).
        max_iterations: Levenberg-Marquardt iterations per solve.
        relative_tolerance: Levenberg-Marquardt stops after a step whose predicted decrease is
            below this fraction of the cost (5e-3 of a cost of a few tens: about a tenth, a few
            tenths of a sigma in the worst direction; the next SCAN's update and the final
            smoothing continue from there). Measured on the Monte Carlo of
            ``comparisons/handheld_fg.py``: 1e-3 gave the same errors and coverage.
        window_scans: factors older than the last this many iterations are summarised by
            their marginal (``None`` keeps every factor live) once the target is known to
            ``linear_fraction`` of its distance.
        linear_fraction: see ``window_scans``.
    """

    phase_sigma_rad: float = 0.1
    multipath_rad: float = 0.3
    multipath_length_m: float = 0.08
    imu_noise_deg: float | None = None
    yaw_bandwidth_s: float = 0.1
    wobble_m: float = 0.02
    walk_wobble_m: float = 0.025
    walk_wobble_frac: float = 0.04
    wobble_knot_s: float = 0.3
    radius_prior_m: tuple[float, float] = (0.45, 0.15)
    radius_bounds_m: tuple[float, float] = (0.25, 0.8)
    radius_walk_m: float = 0.03
    turn_shift_m: float = 0.03
    walk_speed_m_s: tuple[float, float] = (0.9, 0.35)
    walk_lateral_frac: float = 0.05
    imu_wander_deg: float = 2.0
    imu_wander_time_s: float = 3.0
    imu_wander_knot_s: float = 1.0
    heading_drift_deg_per_sqrt_s: float = 0.1
    residual_correlation_m: float = 0.08
    robust_loss: str = "huber"
    wrap_residuals: bool = False
    robust_threshold: float = 2.0
    rssi_sigma_db: float | None = 1.0
    rssi_beam_deg: float = 25.0
    rssi_level_prior_dbm: tuple[float, float] = (-40.0, 10.0)
    target_range_m: float = 15.0
    range_hypotheses_m: tuple[float, ...] = (0.8, 1.8, 4.0, 9.0)
    range_sigma_log: float = 0.4
    max_hypotheses: int = 5
    prune_log_weight: float = 7.0
    merge_mahalanobis: float = 0.5
    report: str = "mean"
    min_run_reads: int = 3
    estimate_height: bool = True
    height_squared_prior_m2: tuple[float, float] = (0.0, 0.1)
    max_iterations: int = 30
    relative_tolerance: float = 5e-3
    window_scans: int | None = 2
    linear_fraction: float = 0.1
