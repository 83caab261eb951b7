"""Solving each hypothesis on its active graph, summarising old factors, smoothing at the end.

Each hypothesis is solved by Levenberg-Marquardt, warm-started, after every SCAN, on dense
normal equations (``fg_rfid.dense_lm``: a window of a few dozen variables, where GTSAM's sparse
machinery and its Python callbacks cost more than the arithmetic; every phase factor of the
window is evaluated in one compiled call, ``fg_rfid._kernels``). Its active graph holds every
factor of the last ``window_scans`` iterations and a linear prior (their marginal,
``fg_rfid.dense_lm.LinearSummary``, from the same dense system) summarising the older ones once
the bank has settled, so an update costs the same however long the walk; :meth:`HypothesisSmoother.smooth` re-solves the whole graph at the end. An iSAM2
smoother was measured in place of the warm-started LM: one Gauss-Newton step per update,
relinearising only what moved, did not converge on these robust, wrapped phase factors (its
errors several times LM's), so it is not used.
"""

from __future__ import annotations

from typing import Any

import gtsam
import numpy as np

from fg_rfid import dense_lm
from fg_rfid.handheld.factor_graph.graph import SessionGraph
from fg_rfid.handheld.factor_graph.hypotheses import Hypothesis
from fg_rfid.handheld.factor_graph.options import HandheldGraphOptions
from fg_rfid.handheld.factor_graph.uncertainty import summary_middle
from fg_rfid.handheld.factor_graph.variables import copy_value, graph_keys, is_pose


class HypothesisSmoother:
    """Brings hypotheses up to date with the shared graph.

    Args:
        graph: the session's factors.
        options: the solver's settings (``max_iterations``, ``relative_tolerance``).
    """

    def __init__(self, graph: SessionGraph, options: HandheldGraphOptions):
        self.graph = graph
        self.options = options

    def update(self, h: Hypothesis) -> dense_lm.DenseSolution:
        """Adds the shared graph's new factors to the hypothesis's active graph and solves it,
        warm-started (:func:`fg_rfid.dense_lm.solve`: dense algebra beats GTSAM's sparse
        elimination on a window this small, and gives the covariance for free); keeps the
        solution and its error."""
        shared = self.graph
        for i in range(h.n_factors, shared.size()):
            h.graph.add(shared.factors.at(i))
            h.natives.append(shared.natives[i])
        h.n_factors = shared.size()
        values, poses = self._active_values(h)
        solution = dense_lm.solve(h.graph, values, self.options.max_iterations, self.options.relative_tolerance,
                                  natives=h.natives, pose_keys=poses)
        h.error = solution.error
        h.values.update(solution.values)
        return solution

    def marginalize(self, h: Hypothesis, boundary: int) -> None:
        """Replaces the hypothesis's factors older than ``boundary`` (an index into the shared
        graph) by their marginal on the variables the newer factors share with them
        (:func:`fg_rfid.dense_lm.marginalize`, on the dense system the solver builds)."""
        if boundary <= h.window_start:
            return
        shared = self.graph
        old = gtsam.NonlinearFactorGraph()
        old_natives: list[Any] = []
        for summary in h.summary:
            old.add(dense_lm.custom_factor(summary))
            old_natives.append(summary)
        for i in range(h.window_start, boundary):
            old.add(shared.factors.at(i))
            old_natives.append(shared.natives[i])
        recent = gtsam.NonlinearFactorGraph()
        recent.add(dense_lm.custom_factor(h.anchor))
        for i in range(boundary, shared.size()):
            recent.add(shared.factors.at(i))
        recent_keys = set(graph_keys(recent))
        old_keys = graph_keys(old)
        keep = sorted(key for key in old_keys if key in recent_keys)
        linearization = gtsam.Values()
        for key in old_keys:
            copy_value(h.values, linearization, key)
        old_poses = {key for key in old_keys if is_pose(key)}
        summary, old_error = dense_lm.marginalize(old, linearization, keep, old_natives, pose_keys=old_poses)
        summary.middle = summary_middle(old, old_natives, linearization, old_poses, keep,
                                        self.options.residual_correlation_m, h.sandwich_blocks)
        # The summary keeps the old factors' shape, not their level: carry the level so that
        # hypotheses stay comparable.
        at_keep = dense_lm.FlatValues(summary.linearization, {k: (int(s), d) for k, s, d in zip(
            summary.keys, np.concatenate([[0], np.cumsum(summary.dims)[:-1]]), summary.dims)})
        r, _ = summary.evaluate(at_keep, False)
        h.summary_error += old_error - 0.5 * float(r @ r)
        h.summary = [summary]
        h.window_start = boundary
        h.graph = gtsam.NonlinearFactorGraph(recent)
        h.graph.add(dense_lm.custom_factor(summary))
        h.natives = [h.anchor] + shared.natives[boundary:] + [summary]

    def smooth(self, h: Hypothesis) -> None:
        """Re-solves the hypothesis on the whole graph (every read of the session), from its
        current estimate, with GTSAM's Levenberg-Marquardt."""
        shared = self.graph
        full = gtsam.NonlinearFactorGraph(shared.factors)
        full.add(dense_lm.custom_factor(h.anchor))
        h.values = gtsam.LevenbergMarquardtOptimizer(full, h.values, self._lm_params()).optimize()
        h.graph, h.summary, h.window_start, h.n_factors = full, [], 0, shared.size()
        h.natives = shared.natives + [h.anchor]
        h.summary_error = 0.0

    def _lm_params(self) -> gtsam.LevenbergMarquardtParams:
        lm = gtsam.LevenbergMarquardtParams()
        lm.setMaxIterations(self.options.max_iterations)
        lm.setRelativeErrorTol(self.options.relative_tolerance)
        return lm

    def _active_values(self, h: Hypothesis) -> tuple[gtsam.Values, set[int]]:
        """The hypothesis's values of the variables its active graph holds, and which of them
        are poses."""
        out = gtsam.Values()
        keys = graph_keys(h.graph)
        for key in keys:
            copy_value(h.values, out, key)
        return out, {key for key in keys if is_pose(key)}
