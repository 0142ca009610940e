"""Trajectory error metrics against ground truth (pure numpy).

An estimate lives in the odom frame (the base pose at its first sample); the
truth in a world frame. ``align_first_pose`` maps the estimate into the
world by the ground-truth pose at the estimate's first sample (interpolated;
for a replay that is the truth's first pose; a live estimate may start
later, when its IMU is calibrated), ``p_w = p_gt0 + Rz(yaw_gt0) p_odom``,
``yaw_w = yaw_gt0 + yaw_odom``: the "first-pose aligned" convention of the
seed's end-position tables, with no fitting that could hide a drift.

* APE: RMS of the position error at every ground-truth stamp inside the
  estimate's time span (the estimate is interpolated there).
* End error: the position error at the last such stamp.
* Drift: end error as a percentage of the ground-truth path length.
* RPE per metre: RMS of the translation error of the motion over consecutive
  stretches of at least 1 m of ground-truth path (the estimate's motion
  expressed in its own frame at the stretch's start, against the truth's):
  drift per metre, blind to where the error began. Pairs and error as evo's
  ``evo_rpe --delta 1 --delta_unit m --pairs_from_reference`` on the associated
  poses (evo's default takes the stretches on the estimate's own path).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "TrajectoryErrors",
    "align_first_pose",
    "at_truth_stamps",
    "path_length",
    "rpe_pairs",
    "trajectory_errors",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class TrajectoryErrors:
    end_x_m: float  # world frame
    end_y_m: float
    end_error_m: float
    ape_rmse_m: float
    ape_max_m: float
    path_length_m: float  # of the estimate
    drift_pct: float  # end error / ground-truth path length * 100
    samples: int
    rpe_1m_m: float = math.nan  # RPE per metre (m of error per >= 1 m stretch), RMS

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def path_length(xy: Array) -> float:
    """Sum of segment lengths of a polyline (m)."""
    if len(xy) < 2:
        return 0.0
    return float(np.sum(np.hypot(np.diff(xy[:, 0]), np.diff(xy[:, 1]))))


def align_first_pose(est: Array, truth: Array) -> Array:
    """Estimate rows ``t, x, y, yaw`` (odom frame) into the world frame of the truth rows."""
    t0 = est[0, 0]
    x0 = float(np.interp(t0, truth[:, 0], truth[:, 1]))
    y0 = float(np.interp(t0, truth[:, 0], truth[:, 2]))
    yaw0 = float(np.interp(t0, truth[:, 0], np.unwrap(truth[:, 3])))
    c, s = math.cos(yaw0), math.sin(yaw0)
    out = est[:, :4].copy()
    out[:, 1] = x0 + c * est[:, 1] - s * est[:, 2]
    out[:, 2] = y0 + s * est[:, 1] + c * est[:, 2]
    out[:, 3] = yaw0 + est[:, 3]
    return out


def at_truth_stamps(est: Array, truth: Array) -> tuple[Array, Array]:
    """The truth rows inside the estimate's time span, and the estimate (world frame,
    first-pose aligned) interpolated at their stamps: ``t, x, y, yaw`` rows each, one
    to one (what the TUM export writes, so that evo associates them exactly)."""
    w = align_first_pose(est, truth)
    gt = truth[(truth[:, 0] >= est[0, 0]) & (truth[:, 0] <= est[-1, 0])]
    if len(gt) == 0:
        raise ValueError("the estimate and the ground truth do not overlap in time")
    at = np.column_stack(
        [gt[:, 0]] + [np.interp(gt[:, 0], w[:, 0], w[:, k]) for k in (1, 2)]
        + [np.interp(gt[:, 0], w[:, 0], np.unwrap(w[:, 3]))]
    )  # fmt: skip
    return gt[:, :4], at


def rpe_pairs(truth_xy: Array, delta_m: float = 1.0) -> list[tuple[int, int]]:
    """Consecutive index pairs at least ``delta_m`` of path apart (evo's rule)."""
    step = np.hypot(np.diff(truth_xy[:, 0]), np.diff(truth_xy[:, 1]))
    ids, run = [0], 0.0
    for i, d in enumerate(step.tolist(), start=1):
        run += d
        if run >= delta_m:
            ids.append(i)
            run = 0.0
    return list(itertools.pairwise(ids))


def _rpe(gt: Array, at: Array, delta_m: float = 1.0) -> float:
    """RMS translation error of the motion over each pair (see the module docstring)."""
    errs = []
    for i, j in rpe_pairs(gt[:, 1:3], delta_m):
        moves = []
        for p in (gt, at):
            c, s = math.cos(p[i, 3]), math.sin(p[i, 3])
            dx, dy = p[j, 1] - p[i, 1], p[j, 2] - p[i, 2]
            moves.append((c * dx + s * dy, -s * dx + c * dy))  # in the frame at i
        errs.append(math.hypot(moves[1][0] - moves[0][0], moves[1][1] - moves[0][1]))
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else math.nan


def trajectory_errors(est: Array, truth: Array) -> TrajectoryErrors:
    """Errors of an odom-frame estimate (``t, x, y, yaw`` rows) against ground truth."""
    w = align_first_pose(est, truth)
    gt, at = at_truth_stamps(est, truth)
    ex, ey = at[:, 1], at[:, 2]
    err = np.hypot(ex - gt[:, 1], ey - gt[:, 2])
    gt_len = path_length(truth[:, 1:3])
    return TrajectoryErrors(
        end_x_m=float(ex[-1]),
        end_y_m=float(ey[-1]),
        end_error_m=float(err[-1]),
        ape_rmse_m=float(np.sqrt(np.mean(err**2))),
        ape_max_m=float(err.max()),
        path_length_m=path_length(w[:, 1:3]),
        drift_pct=float(100.0 * err[-1] / gt_len) if gt_len > 0 else math.nan,
        samples=len(gt),
        rpe_1m_m=_rpe(gt, at),
    )
