"""Camera motion over one exposure from a flow field and a depth map (paper Sec. 4.2, Eq. 5-8).

Convention (docs/design.md): x = [t_x, t_y, t_z, th_x, th_y, th_z] is the camera's motion from
shutter open to shutter close, in the camera optical frame at shutter open (x right, y down,
z forward); a static point X (shutter-open camera coordinates) is seen at X1 = R^T (X - t) at
shutter close, R = exp([th]x). Flow is in pixels, depth in metres, t in metres, th in radians.

The solve is the paper's least squares on the motion-field equations (the linearised flow,
``motion_model="linear"``), followed by default by a few fixed-point steps on the exact
projection X1 = R^T (X - t) (``motion_model="rigid"``): the flow the network predicts is the
displacement between the first and the last instant of the exposure, which the linear model
misreads at high rotation rates (tens of percent of the translation at 5 rad/s, tau = 20 ms).
The exact projection is not odd in the motion, so the fit of the sign-flipped flow is solved
separately (on demand, MotionFit.negated()).
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .intrinsics import Intrinsics

ROBUST_LOSSES = ("none", "huber", "cauchy")
FLOW_SIGNS = ("consistent", "per_pixel")
MOTION_MODELS = ("rigid", "linear")
MIN_POINTS = 6
# Floor of the residual standard deviation (px) used in the covariance, so that an exact fit
# still reports a positive-definite covariance.
MIN_SIGMA_PX = 1e-6
# Per-pixel orientation: most sign/motion alternations per start, then robust steps on the subsample.
_CLIMB_STEPS = 6
_ROBUST_ORIENT_STEPS = 2
# Steps of the fit of the sign-flipped flow (rigid model), which starts third-order close.
_FLIPPED_STEPS = 2
# Largest condition number of the column-scaled normal matrix accepted as a determined fit.
MAX_CONDITION = 1e10

# One motion component's flow term: an array broadcast over the pixels, or the scalar 0.0.
_Term = np.ndarray | float


@dataclass(frozen=True)
class MotionFit:
    """Camera motion across the exposure, optical frame at shutter open (divide by tau for velocities)."""

    translation: np.ndarray  # (3,) m
    rotation: np.ndarray  # (3,) rad, rotation vector
    covariance: np.ndarray  # (6,6) translation then rotation; m^2, rad^2
    residual_rms: float  # px, weighted RMS of the final flow residuals (per flow component)
    num_points: int  # pixels used in the fit
    # Fit of the sign-flipped flow, computed on first use (rigid model; see negated()).
    flipped_fit: Callable[[], MotionFit] | None = field(default=None, repr=False, compare=False)

    @property
    def vector(self) -> np.ndarray:
        """(6,) [t_x, t_y, t_z, th_x, th_y, th_z]."""
        return np.concatenate([self.translation, self.rotation])

    def negated(self) -> MotionFit:
        """The other answer of blur's direction ambiguity: the motion of the sign-flipped flow.

        For the linear model (and any fit built without a solver) this is exactly -x with the same
        covariance. For the rigid model it is the rigid fit of -flow from the same samples, solved
        on first call (from a third-order close start, in two steps): the exact projection is not
        odd in the motion, so -x would keep the second-order error that the rigid model removes.
        """
        if self.flipped_fit is not None:
            return self.flipped_fit()
        return MotionFit(-self.translation, -self.rotation, self.covariance.copy(), self.residual_rms, self.num_points)


def _motion_field_terms(
    x: np.ndarray, y: np.ndarray, inv_depth: _Term, fx: float, fy: float
) -> tuple[tuple[_Term, _Term], ...]:
    """The motion-field equations (docs/design.md): per motion component j = t_x .. th_z, the flow
    (du_j, dv_j) in px of a unit motion at normalised coordinates x, y and inverse depth (1/m).
    Inputs broadcast against each other; a zero term is the scalar 0.0."""
    xy = x * y
    return (
        (-fx * inv_depth, 0.0),
        (0.0, -fy * inv_depth),
        (fx * (x * inv_depth), fy * (y * inv_depth)),
        (fx * xy, fy * (1.0 + y * y)),
        (-fx * (1.0 + x * x), -fy * xy),
        (fx * y, -fy * x),
    )


def motion_field_design(
    x: np.ndarray, y: np.ndarray, inv_depth: np.ndarray, fx: float, fy: float
) -> NDArray[np.float64]:
    """Motion-field matrix at normalised coordinates x, y (N,) and inverse depth (N,), laid out
    (6,2,N): [motion component, flow component (u, v), pixel], so that .reshape(6, 2N) is A^T."""
    a = np.empty((6, 2, x.size))
    for j, terms in enumerate(_motion_field_terms(x, y, inv_depth, fx, fy)):
        a[j, 0], a[j, 1] = terms
    return a


def motion_field_matrix(u: ArrayLike, v: ArrayLike, inv_depth: ArrayLike, intrinsics: Intrinsics) -> np.ndarray:
    """(N,2,6) matrix A with flow_i = A_i x (px) at pixels (u_i, v_i) with inverse depth 1/Z_i (1/m).

    Inputs of any (equal) shape are flattened; fx != fy is allowed (docs/design.md equations).
    """
    u, v, inv_depth = (np.asarray(a, dtype=np.float64).ravel() for a in (u, v, inv_depth))
    if not u.size == v.size == inv_depth.size:
        raise ValueError(f"u, v and inv_depth need equal sizes, got {u.size}, {v.size}, {inv_depth.size}")
    k = intrinsics
    design = motion_field_design((u - k.cx) / k.fx, (v - k.cy) / k.fy, inv_depth, k.fx, k.fy)
    matrix: np.ndarray = design.transpose(2, 1, 0)  # (6,2,N) -> (N,2,6)
    return matrix


def flow_from_motion(
    depth: np.ndarray, intrinsics: Intrinsics, translation: ArrayLike, rotation: ArrayLike
) -> np.ndarray:
    """Linearised flow (2,H,W) in px over the full pixel grid of a depth map (H,W, m) for motion (t, th).

    Computed in float32 for a float32 depth map (the direction check's use), float64 otherwise.
    Pixels with non-finite or non-positive depth get NaN flow.
    """
    depth = np.asarray(depth)
    dtype = np.float32 if depth.dtype == np.float32 else np.float64
    depth = depth.astype(dtype, copy=False)
    if depth.ndim != 2:
        raise ValueError(f"depth must be an (H,W) map in metres, got shape {depth.shape}")
    motion = np.concatenate([np.asarray(translation, float).ravel(), np.asarray(rotation, float).ravel()])
    if motion.shape != (6,):
        raise ValueError("translation and rotation must be 3-vectors (m, rad)")
    h, w = depth.shape
    k = intrinsics
    # Column and row coordinates broadcast, and the translation terms are linear in 1/Z while the
    # rotation terms do not involve it: flow = (1/Z) * sum_t + sum_th without a (6,2,H*W) matrix.
    x = ((np.arange(w) - k.cx) / k.fx).astype(dtype)[None, :]
    y = ((np.arange(h) - k.cy) / k.fy).astype(dtype)[:, None]
    terms = _motion_field_terms(x, y, 1.0, k.fx, k.fy)
    m = motion.tolist()  # Python floats keep float32 arithmetic float32
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_depth = np.where(depth > 0, 1.0 / depth, np.nan).astype(dtype, copy=False)
    flow = np.empty((2, h, w), dtype)
    for c in (0, 1):
        per_depth = m[0] * terms[0][c] + m[1] * terms[1][c] + m[2] * terms[2][c]
        rotational = m[3] * terms[3][c] + (m[4] * terms[4][c] + m[5] * terms[5][c])
        np.multiply(inv_depth, per_depth, out=flow[c])
        flow[c] += rotational
    return flow


def _prior_precision(prior_stddev: ArrayLike | None) -> np.ndarray | None:
    """diag(1 / prior_stddev^2) (6,6) of the zero-mean motion prior, or None when there is none."""
    if prior_stddev is None:
        return None
    sd = np.asarray(prior_stddev, dtype=float)
    if sd.shape != (6,) or not (sd > 0).all():
        raise ValueError(
            f"prior_stddev={prior_stddev!r}: give 6 positive standard deviations [t_x, t_y, t_z (m), "
            "th_x, th_y, th_z (rad)] of the motion over the exposure (np.inf leaves a component free), or None"
        )
    return np.diag(1.0 / sd**2)


def _check_options(
    border_crop: float,
    sample_stride: int,
    robust_loss: str,
    robust_scale: float,
    irls_iterations: int,
    flow_sign: str,
    motion_model: str,
) -> None:
    """ValueError naming the first out-of-range solve option."""
    if not (isinstance(border_crop, (int, float)) and 0 <= border_crop < 0.5):
        raise ValueError(f"border_crop={border_crop!r}: give the fraction dropped at each border, 0 <= f < 0.5")
    if isinstance(sample_stride, bool) or not isinstance(sample_stride, (int, np.integer)) or sample_stride < 1:
        raise ValueError(f"sample_stride={sample_stride!r}: give a positive integer (1 = every pixel)")
    if robust_loss not in ROBUST_LOSSES:
        raise ValueError(f"robust_loss={robust_loss!r}: choose one of {ROBUST_LOSSES}")
    if not (isinstance(robust_scale, (int, float)) and math.isfinite(robust_scale) and robust_scale > 0):
        raise ValueError(f"robust_scale={robust_scale!r}: give a positive scale in pixels")
    if isinstance(irls_iterations, bool) or not isinstance(irls_iterations, (int, np.integer)) or irls_iterations < 0:
        raise ValueError(f"irls_iterations={irls_iterations!r}: give a non-negative integer")
    if flow_sign not in FLOW_SIGNS:
        raise ValueError(f"flow_sign={flow_sign!r}: choose one of {FLOW_SIGNS} (the model's flow_sign metadata)")
    if motion_model not in MOTION_MODELS:
        raise ValueError(f"motion_model={motion_model!r}: choose one of {MOTION_MODELS}")


class TooFewPointsError(ValueError):
    """Fewer than MIN_POINTS usable flow/depth pixels are left for the solve."""


def sample_window(h: int, w: int, border_crop: float, sample_stride: int) -> tuple[slice, slice]:
    """Rows and columns of an (h, w) grid that the solve samples: border_crop of each side dropped, then
    every sample_stride-th point."""
    r0, c0 = round(border_crop * h), round(border_crop * w)
    return slice(r0, h - r0, sample_stride), slice(c0, w - c0, sample_stride)


def check_sampling(h: int, w: int, border_crop: float, sample_stride: int) -> None:
    """ValueError when border_crop and sample_stride leave fewer than MIN_POINTS of an (h, w) grid to the solve."""
    n = _grid_points(h, w, border_crop, sample_stride)
    if n >= MIN_POINTS:
        return
    usable = [f / 1000 for f in range(500) if _grid_points(h, w, f / 1000, sample_stride) >= MIN_POINTS]
    remedy = f"lower border_crop to at most {usable[-1]}" if usable else "lower sample_stride"
    raise ValueError(
        f"border_crop={border_crop} with sample_stride={sample_stride} leaves {n} of the {h}x{w} flow "
        f"grid points to the solve (need >= {MIN_POINTS}); {remedy}"
    )


def _grid_points(h: int, w: int, border_crop: float, sample_stride: int) -> int:
    rows, cols = sample_window(h, w, border_crop, sample_stride)
    return len(range(h)[rows]) * len(range(w)[cols])


def _require_points(n: int, border_crop: float, sample_stride: int) -> None:
    if n < MIN_POINTS:
        raise TooFewPointsError(
            f"only {n} usable flow/depth pixels after masking and border_crop={border_crop}, "
            f"sample_stride={sample_stride} (need >= {MIN_POINTS}): check that depth is finite and > 0 "
            "and flow finite, or lower border_crop / sample_stride"
        )


def check_usable(flow: np.ndarray, depth: np.ndarray, border_crop: float, sample_stride: int) -> None:
    """TooFewPointsError when the flow (2,H,W) and depth (H,W) of a network output leave fewer than MIN_POINTS
    usable pixels (finite flow, finite depth > 0) to :func:`solve_motion_field` with these settings."""
    window = sample_window(depth.shape[0], depth.shape[1], border_crop, sample_stride)
    f, z = flow[:, window[0], window[1]], depth[window]
    with np.errstate(invalid="ignore"):
        n = int(np.count_nonzero(np.isfinite(f[0]) & np.isfinite(f[1]) & np.isfinite(z) & (z > 0)))
    _require_points(n, border_crop, sample_stride)


def _samples(
    flow: ArrayLike,
    depth: ArrayLike,
    valid: ArrayLike | None,
    weights: ArrayLike | None,
    border_crop: float,
    sample_stride: int,
    intrinsics: Intrinsics,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Normalised coordinates x, y (N,), flow (2,N) px, depth (N,) m and weights (N,) of the usable pixels."""
    flow = np.asarray(flow)
    depth = np.asarray(depth)
    if flow.ndim != 3 or flow.shape[0] != 2:
        raise ValueError(f"flow must be (2,H,W) in pixels, got shape {flow.shape}")
    if depth.shape != flow.shape[1:]:
        raise ValueError(f"depth {depth.shape} and flow {flow.shape} disagree: depth must be (H,W) on the flow's grid")
    h, w = depth.shape
    window = sample_window(h, w, border_crop, sample_stride)
    rows, cols = np.arange(h)[window[0]], np.arange(w)[window[1]]
    f = flow[:, window[0], window[1]].astype(np.float64)
    z = depth[window].astype(np.float64)
    with np.errstate(invalid="ignore"):
        keep = np.isfinite(f[0]) & np.isfinite(f[1]) & np.isfinite(z) & (z > 0)
    if valid is not None:
        valid = np.asarray(valid)
        if valid.shape != (h, w):
            raise ValueError(f"valid mask {valid.shape} must match the flow grid {(h, w)}")
        keep &= valid[window].astype(bool)
    wts: np.ndarray | None = None
    if weights is not None:
        weights = np.asarray(weights, dtype=np.float64)
        if weights.shape != (h, w):
            raise ValueError(f"weights {weights.shape} must match the flow grid {(h, w)}")
        if not np.isfinite(weights).all() or (weights < 0).any():
            raise ValueError("weights must be finite and >= 0 (use valid=False or weight 0 to drop pixels)")
        wts = weights[window]
        keep &= wts > 0
    n = int(np.count_nonzero(keep))
    _require_points(n, border_crop, sample_stride)
    k = intrinsics
    x = np.broadcast_to((cols - k.cx) / k.fx, keep.shape)
    y = np.broadcast_to(((rows - k.cy) / k.fy)[:, None], keep.shape)
    if n == keep.size:  # common case: no masked pixel, plain reshapes
        wts = np.ones(n) if wts is None else wts.ravel()
        return x.ravel(), y.ravel(), f.reshape(2, n), z.ravel(), wts
    wts = np.ones(n) if wts is None else wts[keep]
    return x[keep], y[keep], f[:, keep], z[keep], wts


def _normal_equations(
    a: np.ndarray, r: np.ndarray, w: np.ndarray, out: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A^T W A (6,6) and A^T W r (6,) for A laid out (6,2,N), residual r (2,N), pixel weights (N,).

    out: optional (6,2,N) scratch array for W A.
    """
    atw = np.multiply(a, w, out=out).reshape(6, -1)
    return atw @ a.reshape(6, -1).T, atw @ r.reshape(-1)


_NO_NORMAL = "normal0 = A^T W_user A is needed unless a robust loss re-weights every step"
_DEGENERATE = (
    "the flow/depth samples do not constrain all six motion components (degenerate geometry); "
    "use more pixels (lower border_crop or sample_stride) or check the depth map"
)


def _column_scale(m: np.ndarray) -> np.ndarray:
    """1/sqrt(diag) of a normal matrix: equilibrates translation (~f/Z) and rotation (~f) columns."""
    d = np.diag(m)
    if not (d > 0).all():
        raise ValueError(_DEGENERATE)
    scale: np.ndarray = 1.0 / np.sqrt(d)
    return scale


def _solve(m: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solution of the 6x6 normal equations m x = rhs (the final covariance checks the conditioning)."""
    try:
        x: np.ndarray = np.linalg.solve(m, rhs)
    except np.linalg.LinAlgError:
        raise ValueError(_DEGENERATE) from None
    return x


def _inverse_spd(m: np.ndarray) -> np.ndarray:
    """Inverse of a symmetric positive-definite normal matrix; ValueError when it is (nearly) singular."""
    s = _column_scale(m)
    vals, vecs = np.linalg.eigh(m * np.outer(s, s))
    if not vals[0] > MAX_CONDITION**-1 * vals[-1]:
        raise ValueError(_DEGENERATE)
    inverse: np.ndarray = (vecs / vals) @ vecs.T * np.outer(s, s)
    return inverse


def _robust_weights(r: np.ndarray, loss: str, scale: float) -> np.ndarray:
    """IRLS weights (N,) of the huber or cauchy loss on the per-pixel residual length |r_i| (px); r (2,N)."""
    q2 = (r[0] * r[0] + r[1] * r[1]) * (1.0 / scale**2)
    weights: np.ndarray = 1.0 / np.sqrt(np.maximum(q2, 1.0)) if loss == "huber" else 1.0 / (1.0 + q2)
    return weights


def _agree(flow: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Flow (2,N) with each pixel's sign flipped to agree with the predicted flow pred (2,N)."""
    return np.where(flow[0] * pred[0] + flow[1] * pred[1] < 0, -flow, flow)


def _orient_per_pixel(
    flow: np.ndarray, a: np.ndarray, w: np.ndarray, robust_loss: str, robust_scale: float
) -> tuple[np.ndarray, np.ndarray]:
    """Flip each pixel's flow so that all share one sign (flow known only up to a per-pixel sign).

    With signs s_i the least-squares fit leaves the residual |f|^2 - b^T M^-1 b, b = sum_i s_i
    A_i^T W f_i, M = A^T W A; the best signs follow a motion x as s_i = sign(f_i . A_i x), and
    alternating signs <- x, x <- M^-1 b climbs to a local optimum. It starts from
    (a) the motion up to scale of the homogeneous constraints n_i^T A_i x = 0 (n_i the unit normal
        of flow_i), columns scaled by the column norms of A -- not of the stacked constraints,
        whose column for a pure motion along one axis is exactly zero -- and
    (b) the top three generalised eigenvectors of (sum_i w_i g_i g_i^T, M), g_i = A_i^T f_i: the
        sign-free motions whose flow correlates best with the observed flow; (a) alone fails
        under noise, where the directions barely separate t_x from th_y and t_y from th_x.
    The climb runs on every 4th pixel with flow lengths capped at twice their median (an outlier
    oriented to agree with any motion would otherwise pull that motion along); the winner (least
    residual) takes a few robust steps there (uncapped) and orients all pixels. Returns the flow
    up to one global sign and the winner's motion (the start of the full fit).
    """
    sub = slice(None, None, 4) if flow.shape[1] >= 4 * 64 else slice(None)
    raw, as_, ws = flow[:, sub], a[:, :, sub], w[sub]
    mag = np.sqrt(raw[0] * raw[0] + raw[1] * raw[1])
    cap = 2.0 * float(np.median(mag[ws > 0]))
    fs = raw * np.minimum(1.0, cap / np.maximum(mag, 1e-300))
    normal, _ = _normal_equations(as_, fs, ws)
    s = _column_scale(normal)
    ms = normal * np.outer(s, s)
    g = (as_[:, 0] * fs[0] + as_[:, 1] * fs[1]) * s[:, None]  # (6,n) scaled A_i^T f_i

    unit = np.sqrt(ws) / np.maximum(mag, 1e-12 * max(float(mag.max()), 1e-300))
    c = (as_[:, 1] * (fs[0] * unit) - as_[:, 0] * (fs[1] * unit)) * s[:, None]  # rows n_i^T A_i, scaled
    try:
        inv_l = np.linalg.inv(np.linalg.cholesky(ms))
    except np.linalg.LinAlgError:
        raise ValueError(_DEGENERATE) from None
    _, vecs = np.linalg.eigh(inv_l @ ((g * ws) @ g.T) @ inv_l.T)
    starts = np.column_stack([np.linalg.eigh(c @ c.T)[1][:, 0], inv_l.T @ vecs[:, -3:]])  # (6,4)
    inv_ms = inv_l.T @ inv_l
    gw = g * ws

    x, signs = starts, None  # all four climbs at once: column k is start k
    for _ in range(_CLIMB_STEPS):
        new = np.where(x.T @ g < 0, -1.0, 1.0)  # (4,n)
        if signs is not None and np.array_equal(new, signs):
            break
        signs = new
        b = gw @ signs.T  # (6,4): sum_i w_i s_i g_i per climb
        x = inv_ms @ b
    best_x = x[:, int(np.argmax(np.einsum("jk,jk->k", b, x)))]
    motion = best_x * s
    for _ in range(_ROBUST_ORIENT_STEPS if robust_loss != "none" else 0):
        pred = np.tensordot(motion, as_, axes=1)
        oriented = _agree(raw, pred)
        weights = ws * _robust_weights(oriented - pred, robust_loss, robust_scale)
        motion = _solve(*_normal_equations(as_, oriented, weights))
    return _agree(flow, np.tensordot(motion, a, axes=1)), motion


class _RigidProjection:
    """Exact flow of the shutter-open points X under motion x: proj(R^T (X - t)) - p, R = exp([th]x)."""

    def __init__(self, x: np.ndarray, y: np.ndarray, depth: np.ndarray, fx: float, fy: float) -> None:
        self.x, self.y, self.depth, self.fx, self.fy = x, y, depth, fx, fy
        self.points = np.stack([x * depth, y * depth, depth], axis=1)  # (N,3) m, shutter-open frame

    def flow(self, motion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flow (2,N) px and the mask (N,) of points still in front of the camera (others get flow 0)."""
        rot, _ = cv2.Rodrigues(motion[3:])
        transform = np.zeros((4, 4))
        transform[:3, :3] = rot.T
        transform[:3, 3] = -rot.T @ motion[:3]
        transform[3] = transform[2]  # homogeneous w = z: the output is (x1/z1, y1/z1, 1)
        front = self.points @ transform[2, :3] + transform[2, 3] > 1e-6 * self.depth
        proj = cv2.perspectiveTransform(self.points[:, None, :], transform)
        flow = np.empty((2, self.x.size))
        np.subtract(proj[:, 0, 0], self.x, out=flow[0])
        np.subtract(proj[:, 0, 1], self.y, out=flow[1])
        flow[0] *= self.fx
        flow[1] *= self.fy
        if not front.all():
            flow[:, ~front] = 0.0
        return flow, front


class _Refinement:
    """Robust and exact-projection steps after the linear solve, shared by a fit and its flipped fit.

    Fixed-point steps x += (A^T W A)^-1 A^T W r(x) with A the motion-field matrix at shutter open:
    the weights follow the robust loss, the residual r the chosen model (for the rigid model the
    steps converge to the exact solution, gaining about -log10 |th| digits each).
    """

    def __init__(
        self,
        a: np.ndarray,
        w_user: np.ndarray,
        rigid: _RigidProjection | None,
        robust_loss: str,
        robust_scale: float,
        per_pixel: bool,
        prior: np.ndarray | None,
    ) -> None:
        self.a, self.a_t, self.w_user, self.rigid = a, a.reshape(6, -1), w_user, rigid
        self.robust_loss, self.robust_scale, self.per_pixel = robust_loss, robust_scale, per_pixel
        self.prior = prior  # (6,6) prior precision diag(1/sd^2) or None
        self.scratch = np.empty_like(a)

    def _prior_term(self, r: np.ndarray, w: np.ndarray) -> _Term:
        """sigma^2 diag(1/sd^2): the prior's share of the normal matrix at the residual noise sigma^2 (px^2)."""
        if self.prior is None:
            return 0.0
        sigma2 = max(float(w @ (r[0] * r[0] + r[1] * r[1])) / (2.0 * max(float(w.sum()), 1e-300)), MIN_SIGMA_PX**2)
        term: np.ndarray = sigma2 * self.prior
        return term

    def _predict(self, m: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """Model flow (2,N) of motion m and, for the rigid model, the in-front mask (None: all in front)."""
        if self.rigid is None:
            return (m @ self.a_t).reshape(2, -1), None
        pred, front = self.rigid.flow(m)
        return pred, (None if front.all() else front)

    def _flipped(
        self,
        f: np.ndarray,
        w: np.ndarray,
        normal: np.ndarray,
        motion: np.ndarray,
        normal0: np.ndarray | None,
        fit: MotionFit,
    ) -> MotionFit:
        """The fit of -f given the fit of f (motion, final weights w and normal matrix).

        The fit is odd + even in the flow: the weighted linear fit L (odd) flips, the rest (even,
        second order) does not, so the fit of -f starts at x - 2 L, already third-order close.
        """
        odd = _solve(normal, self.a_t @ (f * w).reshape(-1))  # normal includes the prior's term
        return self.fit(-f, motion - 2.0 * odd, normal0, _FLIPPED_STEPS, fit)

    def fit(
        self, f: np.ndarray, start: np.ndarray, normal0: np.ndarray | None, steps: int, flipped: MotionFit | None = None
    ) -> MotionFit:
        """Refine the start motion of flow f (2,N) in `steps` steps; normal0 = A^T W_user A (None
        only when every step re-weights, i.e. with a robust loss and steps >= 1).

        Per-pixel signs are re-oriented to the prediction every step; the least-squares target
        is the EM expectation of the signed flow, tanh(f.p / sigma^2) f, which keeps pixels whose
        flow is as small as the noise from inflating the motion. With a prior each step solves
        (A^T W A + sigma^2 P) dx = A^T W r - sigma^2 P x (the MAP estimate under the zero-mean
        prior of precision P, sigma^2 the current residual variance). flipped: the already known
        fit of -f (when this is that fit's flipped fit).
        """
        motion, normal, w = start, normal0, self.w_user
        for _ in range(steps):
            pred, front = self._predict(motion)
            if self.per_pixel:
                dot = f[0] * pred[0] + f[1] * pred[1]
                f = np.where(dot < 0, -f, f)
            r = f - pred
            reweight = self.robust_loss != "none" or front is not None
            if reweight:
                w = self.w_user
                if self.robust_loss != "none":
                    w = w * _robust_weights(r, self.robust_loss, self.robust_scale)
                if front is not None:
                    w = w * front
            if self.per_pixel:
                sigma2 = max(float(w @ (r[0] * r[0] + r[1] * r[1])) / (2.0 * float(w.sum())), MIN_SIGMA_PX**2)
                r = f * np.tanh(np.abs(dot) * (1.0 / sigma2)) - pred
            if reweight:
                normal, rhs = _normal_equations(self.a, r, w, self.scratch)
            else:
                rhs = self.a_t @ (r * w).reshape(-1)
            if normal is None:
                raise ValueError(_NO_NORMAL)
            prior = self._prior_term(r, w)
            motion = motion + _solve(normal + prior, rhs - prior @ motion if self.prior is not None else rhs)

        pred, front = self._predict(motion)
        if self.per_pixel:
            f = _agree(f, pred)
        r = f - pred
        if front is not None and (w[~front] > 0).any():
            w = w * front
            normal, _ = _normal_equations(self.a, r, w, self.scratch)
        n_used = int(np.count_nonzero(w > 0))
        if n_used < MIN_POINTS:
            raise ValueError(f"only {n_used} pixels keep a positive weight after the robust fit; raise robust_scale")
        weighted_sq = float(w @ (r[0] * r[0] + r[1] * r[1]))
        sigma2 = max(weighted_sq / (2 * n_used - 6), MIN_SIGMA_PX**2)
        if normal is None:
            raise ValueError(_NO_NORMAL)
        normal = normal + self._prior_term(r, w)
        cov = sigma2 * _inverse_spd(normal)
        rms = math.sqrt(weighted_sq / (2.0 * float(w.sum())))
        flip = None
        if self.rigid is not None:
            # The pair (fit, flipped fit) refers to each other weakly in one direction, so that a fit
            # nobody holds is freed at once (a reference cycle would keep its arrays until the
            # garbage collector runs: megabytes per frame in a node).
            known = weakref.ref(flipped) if flipped is not None else None

            @cache
            def solved() -> MotionFit:
                fit = this()
                if fit is None:  # unreachable: flip is called through the fit
                    raise ReferenceError("the fit of this flow was freed")
                return self._flipped(f, w, normal, motion, normal0, fit)

            def flip() -> MotionFit:
                other = known() if known is not None else None
                return other if other is not None else solved()

        result = MotionFit(motion[:3].copy(), motion[3:].copy(), 0.5 * (cov + cov.T), rms, n_used, flip)
        this = weakref.ref(result)
        return result


def solve_motion_field(
    flow: np.ndarray,
    depth: np.ndarray,
    intrinsics: Intrinsics,
    *,
    valid: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    border_crop: float = 0.05,
    sample_stride: int = 1,
    robust_loss: str = "none",
    robust_scale: float = 1.0,
    irls_iterations: int = 3,
    flow_sign: str = "consistent",
    motion_model: str = "rigid",
    prior_stddev: np.ndarray | None = None,
) -> MotionFit:
    """Least-squares camera motion over the exposure from flow (2,H,W, px) and depth (H,W, m).

    intrinsics: at the flow grid's resolution. valid / weights: optional (H,W) mask and
    non-negative per-pixel weights. Non-finite flow and non-finite or non-positive depth are masked.
    border_crop: fraction of width/height dropped at each border; sample_stride: every k-th pixel.
    robust_loss "huber" / "cauchy": IRLS on the per-pixel residual length with robust_scale (px).
    irls_iterations: re-weighting (robust loss), exact-projection (rigid model) and re-orientation
        (per-pixel signs, at least one) steps after the first linear solve; none are run for
        robust_loss="none" with motion_model="linear" and consistent signs.
    flow_sign: "consistent" (one sign for the whole field) or "per_pixel" (each pixel's vector
        known only up to its own sign: the pixels are oriented first).
    motion_model: "rigid" (exact projection, default) or "linear" (the motion-field equations only).
    prior_stddev: optional (6,) standard deviations [t (m), th (rad)] of a zero-mean Gaussian prior
        on the motion over the exposure: the fit becomes the MAP estimate, which shrinks the
        components the flow constrains poorly (translation when depth or flow is noisy, the
        t_x/th_y and t_y/th_x trade-offs) towards zero; np.inf leaves a component free.
    The result is the motion of the flow as given, i.e. up to blur's global sign: take the other
    sign with MotionFit.negated() (exact for both models), not by negating the vector.
    covariance = sigma^2 (A^T W A)^-1 with A the motion-field matrix, W the final weights,
    sigma^2 = sum(w |r|^2) / (2N - 6) from the final residuals; with a prior of precision P the
    posterior sigma^2 (A^T W A + s^2 P)^-1, s^2 = sum(w |r|^2) / (2 sum(w)).
    """
    _check_options(border_crop, sample_stride, robust_loss, robust_scale, irls_iterations, flow_sign, motion_model)
    if not isinstance(intrinsics, Intrinsics):
        raise ValueError(f"intrinsics must be an Intrinsics(fx, fy, cx, cy) at the flow grid, got {type(intrinsics)}")
    intrinsics.validate()
    prior = _prior_precision(prior_stddev)
    x, y, f, z, w_user = _samples(flow, depth, valid, weights, border_crop, sample_stride, intrinsics)
    a = motion_field_design(x, y, 1.0 / z, intrinsics.fx, intrinsics.fy)
    rigid = _RigidProjection(x, y, z, intrinsics.fx, intrinsics.fy) if motion_model == "rigid" else None
    per_pixel = flow_sign == "per_pixel"
    steps = 0 if (robust_loss == "none" and rigid is None and not per_pixel and prior is None) else irls_iterations
    if per_pixel or prior is not None:
        steps = max(steps, 1)  # the start is not the least-squares / MAP solution of all pixels
    refinement = _Refinement(a, w_user, rigid, robust_loss, robust_scale, per_pixel, prior)
    if per_pixel:
        f, start = _orient_per_pixel(f, a, w_user, robust_loss, robust_scale)
        # A robust fit forms its own normal matrix in every step (steps >= 1 here).
        normal = _normal_equations(a, f, w_user)[0] if robust_loss == "none" else None
    else:
        normal, rhs = _normal_equations(a, f, w_user)
        start = _solve(normal, rhs)
    return refinement.fit(f, start, normal, steps)


__all__ = [
    "MotionFit",
    "TooFewPointsError",
    "check_sampling",
    "check_usable",
    "flow_from_motion",
    "motion_field_matrix",
    "sample_window",
    "solve_motion_field",
]
