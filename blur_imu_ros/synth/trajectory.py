"""Smooth 6-DoF camera trajectories.

Poses are camera-to-world: a point X_c in the camera optical frame (REP 103: x right,
y down, z forward) is at X_w = R_wc X_c + p_w in the world. The orientation is integrated
from the camera's body angular velocity omega(t) (rad/s, optical frame); the position is
either an explicit world-frame function (bounded, for long sequences) or integrated from a
body-frame linear velocity (for single exposures).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .rotations import exp_so3_batch, log_so3

VectorFn = Callable[[np.ndarray], np.ndarray]  # times (N,) -> (N,3)
_ONE_MOTION = "give either body_velocity or world_position (+ world_velocity)"


class Trajectory:
    """Camera trajectory on [0, duration] s, integrated on a fine grid of step dt (s)."""

    def __init__(
        self,
        r0: np.ndarray,
        p0: np.ndarray,
        omega_body: VectorFn,
        duration: float,
        dt: float,
        *,
        body_velocity: VectorFn | None = None,
        world_position: VectorFn | None = None,
        world_velocity: VectorFn | None = None,
    ) -> None:
        if (body_velocity is None) == (world_position is None):
            raise ValueError(_ONE_MOTION)
        if world_position is not None and world_velocity is None:
            raise ValueError("world_position needs its derivative world_velocity")
        self.dt = float(dt)
        self.duration = float(duration)
        self._omega = omega_body
        self._body_v = body_velocity
        self._world_p = world_position
        self._world_v = world_velocity
        n = max(1, int(np.ceil(duration / dt))) + 1
        grid = np.arange(n) * self.dt
        mid = grid[:-1] + 0.5 * self.dt
        steps = exp_so3_batch(omega_body(mid) * self.dt)
        rot = np.empty((n, 3, 3))
        rot[0] = r0
        for i in range(n - 1):
            rot[i + 1] = rot[i] @ steps[i]
        self._grid_r = rot
        if body_velocity is not None:
            half = exp_so3_batch(omega_body(grid[:-1] + 0.25 * self.dt) * (0.5 * self.dt))
            r_mid = rot[:-1] @ half
            dp = np.einsum("nij,nj->ni", r_mid, body_velocity(mid)) * self.dt
            self._grid_p = np.concatenate([np.asarray(p0, float)[None], p0 + np.cumsum(dp, axis=0)])

    def poses(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_wc (N,3,3) and p_w (N,3) at times (N,) s, clamped to [0, duration]."""
        t = np.clip(np.atleast_1d(np.asarray(times, dtype=np.float64)), 0.0, self.duration)
        k = np.minimum((t / self.dt).astype(np.int64), len(self._grid_r) - 2)
        k = np.maximum(k, 0)
        h = t - k * self.dt
        t0 = k * self.dt
        r = self._grid_r[k] @ exp_so3_batch(self._omega(t0 + 0.5 * h) * h[:, None])
        if self._world_p is not None:
            p = self._world_p(t)
        elif self._body_v is not None:
            r_mid = self._grid_r[k] @ exp_so3_batch(self._omega(t0 + 0.25 * h) * (0.5 * h)[:, None])
            p = self._grid_p[k] + np.einsum("nij,nj->ni", r_mid, self._body_v(t0 + 0.5 * h)) * h[:, None]
        else:
            raise ValueError(_ONE_MOTION)
        return r, p

    def velocities(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera angular (rad/s) and linear (m/s) velocity (N,3) at times, in the camera optical frame."""
        t = np.atleast_1d(np.asarray(times, dtype=np.float64))
        omega = self._omega(t)
        if self._body_v is not None:
            return omega, self._body_v(t)
        if self._world_v is None:
            raise ValueError(_ONE_MOTION)
        r, _ = self.poses(t)
        return omega, np.einsum("nji,nj->ni", r, self._world_v(t))


@dataclass(frozen=True)
class RelativeMotion:
    """Camera motion between two instants in the optical frame at the first: X1 = R^T (X0 - t)."""

    rotation_matrix: np.ndarray  # (3,3) R = R_wc0^T R_wc1
    translation: np.ndarray  # (3,) m, t = R_wc0^T (p1 - p0)

    @property
    def rotation(self) -> np.ndarray:
        """Rotation vector (rad) of rotation_matrix."""
        return log_so3(self.rotation_matrix)


def relative_motion(r0: np.ndarray, p0: np.ndarray, r1: np.ndarray, p1: np.ndarray) -> RelativeMotion:
    """Motion of the camera from pose (r0, p0) to pose (r1, p1), both camera-to-world."""
    return RelativeMotion(r0.T @ r1, r0.T @ (p1 - p0))


def polynomial(coeffs: np.ndarray, t_ref: float) -> VectorFn:
    """Vector polynomial sum_k coeffs[k] (t - t_ref)^k / k!, coeffs (K,3)."""
    coeffs = np.asarray(coeffs, dtype=np.float64)
    factorial = np.cumprod(np.concatenate([[1.0], np.arange(1, len(coeffs))]))

    def fn(t: np.ndarray) -> np.ndarray:
        s = np.atleast_1d(np.asarray(t, dtype=np.float64))[:, None] - t_ref
        out = np.zeros((s.shape[0], 3))
        for k, c in enumerate(coeffs):
            out += c[None] * s**k / factorial[k]
        return out

    return fn


@dataclass(frozen=True)
class SinusoidSum:
    """Vector signal offset + sum_k amp_k sin(2 pi f_k t + phase_k); amp (K,3), freq (K,), phase (K,3)."""

    offset: np.ndarray
    amp: np.ndarray
    freq: np.ndarray
    phase: np.ndarray

    def value(self, t: np.ndarray) -> np.ndarray:
        arg = 2 * np.pi * np.atleast_1d(t)[:, None, None] * self.freq[None, :, None] + self.phase[None]
        return self.offset[None] + np.sum(self.amp[None] * np.sin(arg), axis=1)

    def derivative(self, t: np.ndarray) -> np.ndarray:
        w = 2 * np.pi * self.freq
        arg = 2 * np.pi * np.atleast_1d(t)[:, None, None] * self.freq[None, :, None] + self.phase[None]
        return np.sum((self.amp * w[:, None])[None] * np.cos(arg), axis=1)
