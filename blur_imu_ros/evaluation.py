"""Accuracy of velocity estimates against ground truth (a gyro's angular velocity and/or a reference twist).

Ground truth is brought into the estimates' frame by a fixed rotation (v_est_frame = R @ v_gt_frame) and
onto the camera clock by a time offset (t_camera = t_gt + time_offset), then linearly interpolated to each
estimate's stamp; estimates outside the ground truth's time span, or between two samples further apart
than ``max_gap``, are not compared. Metrics follow the paper's Tables 1-2 (per-axis RMSE and the
zero-velocity baseline, i.e. the RMS of the ground truth itself) and Fig. 5 (error-norm distribution).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


def json_list(values: np.ndarray) -> list[float | None]:
    """Floats for JSON, None where a value is not finite (a ratio over a zero baseline)."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, dtype=float).reshape(-1)]


STAMP_TOLERANCE = 1e-6  # s: stamps this close are the same instant (Series.interpolate)


@dataclass(frozen=True)
class Series:
    """A 3-vector signal sampled at increasing stamps: stamps (N,) s, values (N,3)."""

    stamps: np.ndarray
    values: np.ndarray

    @classmethod
    def from_samples(cls, stamps: Any, values: Any, what: str = "ground truth") -> Series:
        """Sorted by stamp; non-finite samples and repeated stamps (the later one) dropped."""
        t = np.asarray(stamps, dtype=float).reshape(-1)
        v = np.asarray(values, dtype=float).reshape(-1, 3) if np.size(values) else np.zeros((0, 3))
        if t.shape[0] != v.shape[0]:
            raise ValueError(f"{what}: {t.shape[0]} stamps but {v.shape[0]} values")
        keep = np.isfinite(t) & np.isfinite(v).all(axis=1)
        t, v = t[keep], v[keep]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        if t.size > 1:
            unique = np.append(np.diff(t) > 0, True)
            t, v = t[unique], v[unique]
        return cls(t, v)

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    def transformed(self, rotation: np.ndarray | None = None, time_offset: float = 0.0) -> Series:
        """This series rotated into another frame (values @ R^T) and shifted in time by ``time_offset`` s."""
        r = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        return Series(self.stamps + float(time_offset), self.values @ r.T)

    def interpolate(self, query: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
        """Values at ``query`` stamps (M,3) and a mask (M,) of the stamps that ground truth covers.

        Covered: inside [first, last] stamp with the two bracketing samples at most ``max_gap`` s apart
        (a stamp equal to a sample is always covered). Equal means within STAMP_TOLERANCE: float seconds at
        the epoch's magnitude resolve about 0.2 us, so a frame's mid-exposure computed from its header stamp
        and a ground-truth sample stamped at that instant can differ by that much.
        """
        q = np.asarray(query, dtype=float).reshape(-1)
        out = np.full((q.size, 3), np.nan)
        if len(self) == 0 or q.size == 0:
            return out, np.zeros(q.size, dtype=bool)
        t = self.stamps
        right = np.clip(np.searchsorted(t, q - STAMP_TOLERANCE, side="left"), 0, t.size - 1)
        left = np.clip(right - 1, 0, t.size - 1)
        exact = np.abs(t[right] - q) <= STAMP_TOLERANCE
        inside = (q >= t[0] - STAMP_TOLERANCE) & (q <= t[-1] + STAMP_TOLERANCE)
        covered = inside & (exact | (t[right] - t[left] <= max_gap))
        for axis in range(3):
            out[:, axis] = np.interp(q, t, self.values[:, axis])
        out[~covered] = np.nan
        return out, covered


@dataclass(frozen=True)
class GroundTruth:
    """Reference angular velocity (rad/s) and/or linear velocity (m/s), already in the estimates' frame."""

    angular: Series | None = None
    linear: Series | None = None


class GroundTruthCollector:
    """Gathers ground-truth samples from messages (duck-typed: rclpy, rosbags ROS 1 or ROS 2 alike).

    sensor_msgs/Imu gives angular velocity (a gyro); geometry_msgs/TwistStamped or
    TwistWithCovarianceStamped give linear and angular velocity. With both, the Imu supplies the
    angular velocity and the twist the linear one.
    """

    def __init__(self) -> None:
        self._imu: list[tuple[float, tuple[float, float, float]]] = []
        self._twist: list[tuple[float, tuple[float, float, float], tuple[float, float, float]]] = []

    def add_imu(self, stamp: float, msg: Any) -> None:
        self._imu.append((stamp, _xyz(msg.angular_velocity)))

    def add_twist(self, stamp: float, msg: Any) -> None:
        twist = msg.twist.twist if hasattr(msg.twist, "twist") else msg.twist
        self._twist.append((stamp, _xyz(twist.linear), _xyz(twist.angular)))

    @property
    def empty(self) -> bool:
        return not (self._imu or self._twist)

    def build(self, rotation: np.ndarray | None = None, time_offset: float = 0.0) -> GroundTruth:
        """Series in the estimates' frame (v = R v_gt) on the camera clock (t = t_gt + time_offset)."""
        angular = linear = None
        if self._twist:
            t = [s[0] for s in self._twist]
            linear = Series.from_samples(t, [s[1] for s in self._twist], "twist ground truth")
            angular = Series.from_samples(t, [s[2] for s in self._twist], "twist ground truth")
        if self._imu:
            angular = Series.from_samples([s[0] for s in self._imu], [s[1] for s in self._imu], "imu ground truth")
        return GroundTruth(
            None if angular is None else angular.transformed(rotation, time_offset),
            None if linear is None else linear.transformed(rotation, time_offset),
        )


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


@dataclass(frozen=True)
class AxisMetrics:
    """Accuracy of one 3-vector quantity (angular in rad/s or linear in m/s).

    rmse / rmse_zero_velocity / rmse_ratio: per axis x y z; the zero-velocity baseline predicts 0.
    rmse_ratio < 1 means better than standing still. sign_accuracy: fraction of compared estimates whose
    component along the ground truth's dominant axis has the ground truth's sign, over estimates whose
    dominant ground-truth component exceeds ``sign_min_magnitude`` (near rest the sign is meaningless).
    direction_error_deg / magnitude_ratio: medians, over the estimates whose ground truth's norm exceeds
    ``sign_min_magnitude``, of the angle (deg) between estimate and ground truth (90 for a zero estimate) and of
    |estimate| / |ground truth|: whether an error is the direction or the scale (e.g. v from a network depth
    whose scale is off); None without such estimates.
    """

    compared: int
    rmse: np.ndarray
    rmse_zero_velocity: np.ndarray
    rmse_ratio: np.ndarray
    rmse_norm: float
    rmse_norm_zero_velocity: float
    median_error_norm: float
    p90_error_norm: float
    sign_accuracy: float | None
    sign_compared: int
    sign_min_magnitude: float
    direction_error_deg: float | None = None
    magnitude_ratio: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "compared": self.compared,
            "rmse": json_list(self.rmse),
            "rmse_zero_velocity": json_list(self.rmse_zero_velocity),
            "rmse_ratio": json_list(self.rmse_ratio),
            "rmse_norm": self.rmse_norm,
            "rmse_norm_zero_velocity": self.rmse_norm_zero_velocity,
            "median_error_norm": self.median_error_norm,
            "p90_error_norm": self.p90_error_norm,
            "sign_accuracy": self.sign_accuracy,
            "sign_compared": self.sign_compared,
            "sign_min_magnitude": self.sign_min_magnitude,
            "direction_error_deg": self.direction_error_deg,
            "magnitude_ratio": self.magnitude_ratio,
        }


@dataclass(frozen=True)
class Comparison:
    """Estimates next to interpolated ground truth, for metrics and plots."""

    stamps: np.ndarray  # (M,) s, the estimates' stamps
    estimate: np.ndarray  # (M,3)
    truth: np.ndarray  # (M,3), NaN where not covered
    covered: np.ndarray  # (M,) bool
    metrics: AxisMetrics | None  # None when no estimate is covered

    @property
    def error_norm(self) -> np.ndarray:
        """|estimate - truth| of the covered estimates."""
        return np.linalg.norm(self.estimate[self.covered] - self.truth[self.covered], axis=1)


@dataclass(frozen=True)
class Evaluation:
    angular: Comparison | None
    linear: Comparison | None

    def metrics(self) -> dict[str, Any]:
        """The metrics.json keys of docs/design.md (None where there is no ground truth)."""
        ang = self.angular.metrics if self.angular else None
        lin = self.linear.metrics if self.linear else None

        def get(m: AxisMetrics | None, name: str) -> Any:
            if m is None:
                return None
            value = getattr(m, name)
            return json_list(value) if isinstance(value, np.ndarray) else value

        primary = ang if ang is not None and ang.sign_accuracy is not None else lin
        return {
            "rmse_angular": get(ang, "rmse"),
            "rmse_linear": get(lin, "rmse"),
            "rmse_angular_zero_velocity": get(ang, "rmse_zero_velocity"),
            "rmse_linear_zero_velocity": get(lin, "rmse_zero_velocity"),
            "rmse_ratio_angular": get(ang, "rmse_ratio"),
            "rmse_ratio_linear": get(lin, "rmse_ratio"),
            "sign_accuracy": get(primary, "sign_accuracy"),
            "sign_accuracy_angular": get(ang, "sign_accuracy"),
            "sign_accuracy_linear": get(lin, "sign_accuracy"),
            "median_error_angular": get(ang, "median_error_norm"),
            "p90_error_angular": get(ang, "p90_error_norm"),
            "median_error_linear": get(lin, "median_error_norm"),
            "p90_error_linear": get(lin, "p90_error_norm"),
            "compared_angular": get(ang, "compared") or 0,
            "compared_linear": get(lin, "compared") or 0,
            "angular": ang.to_dict() if ang else None,
            "linear": lin.to_dict() if lin else None,
        }


def axis_metrics(estimate: np.ndarray, truth: np.ndarray, sign_min_magnitude: float) -> AxisMetrics:
    """Metrics of (M,3) estimates against (M,3) ground truth (all rows compared, M >= 1)."""
    est = np.asarray(estimate, dtype=float).reshape(-1, 3)
    gt = np.asarray(truth, dtype=float).reshape(-1, 3)
    if est.shape != gt.shape or est.shape[0] == 0:
        raise ValueError(f"axis_metrics needs equal non-empty (M,3) arrays, got {est.shape} and {gt.shape}")
    err = est - gt
    rmse = np.sqrt(np.mean(err**2, axis=0))
    zero = np.sqrt(np.mean(gt**2, axis=0))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(zero > 0, rmse / np.where(zero > 0, zero, 1.0), np.inf)
    norms = np.linalg.norm(err, axis=1)
    dominant = np.argmax(np.abs(gt), axis=1)
    rows = np.arange(gt.shape[0])
    gt_dom = gt[rows, dominant]
    est_dom = est[rows, dominant]
    usable = np.abs(gt_dom) > sign_min_magnitude
    sign_n = int(usable.sum())
    sign_acc = float(np.mean(np.sign(est_dom[usable]) == np.sign(gt_dom[usable]))) if sign_n else None
    gt_norm, est_norm = np.linalg.norm(gt, axis=1), np.linalg.norm(est, axis=1)
    moving = gt_norm > sign_min_magnitude
    direction = magnitude = None
    if moving.any():
        dot = np.einsum("ij,ij->i", est[moving], gt[moving])
        cosine = dot / (gt_norm[moving] * np.maximum(est_norm[moving], 1e-300))
        direction = float(np.median(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))))
        magnitude = float(np.median(est_norm[moving] / gt_norm[moving]))
    return AxisMetrics(
        compared=int(est.shape[0]),
        rmse=rmse,
        rmse_zero_velocity=zero,
        rmse_ratio=ratio,
        rmse_norm=float(np.sqrt(np.mean(norms**2))),
        rmse_norm_zero_velocity=float(np.sqrt(np.mean(np.sum(gt**2, axis=1)))),
        median_error_norm=float(np.median(norms)),
        p90_error_norm=float(np.percentile(norms, 90)),
        sign_accuracy=sign_acc,
        sign_compared=sign_n,
        sign_min_magnitude=float(sign_min_magnitude),
        direction_error_deg=direction,
        magnitude_ratio=magnitude,
    )


def compare(stamps: np.ndarray, estimate: np.ndarray, truth: Series, max_gap: float, sign_min: float) -> Comparison:
    """Interpolate ``truth`` to the estimates' ``stamps`` and compute metrics over the covered ones."""
    t = np.asarray(stamps, dtype=float).reshape(-1)
    est = np.asarray(estimate, dtype=float).reshape(-1, 3)
    gt, covered = truth.interpolate(t, max_gap)
    metrics = axis_metrics(est[covered], gt[covered], sign_min) if covered.any() else None
    return Comparison(t, est, gt, covered, metrics)


@dataclass(frozen=True)
class EvaluationOptions:
    """max_gap: longest interval (s) between GT samples to interpolate across.
    sign_min_angular / sign_min_linear: smallest dominant GT component (rad/s, m/s) counted in sign accuracy.
    """

    max_gap: float = 0.2
    sign_min_angular: float = 0.05
    sign_min_linear: float = 0.02


def evaluate(
    stamps: np.ndarray,
    angular: np.ndarray,
    linear: np.ndarray,
    truth: GroundTruth,
    options: EvaluationOptions | None = None,
) -> Evaluation:
    """Compare estimates (stamps (M,) s, angular (M,3) rad/s, linear (M,3) m/s) with ground truth."""
    opt = options or EvaluationOptions()
    ang = lin = None
    if truth.angular is not None:
        ang = compare(stamps, angular, truth.angular, opt.max_gap, opt.sign_min_angular)
    if truth.linear is not None:
        lin = compare(stamps, linear, truth.linear, opt.max_gap, opt.sign_min_linear)
    return Evaluation(ang, lin)


__all__ = [
    "AxisMetrics",
    "Comparison",
    "Evaluation",
    "EvaluationOptions",
    "GroundTruth",
    "GroundTruthCollector",
    "Series",
    "axis_metrics",
    "compare",
    "evaluate",
    "json_list",
]
