"""The differentiable torch solver used in training gives the numpy solver's answer."""

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch is the [train] extra")

from blur_imu_ros.intrinsics import Intrinsics  # noqa: E402
from blur_imu_ros.solver import flow_from_motion, solve_motion_field  # noqa: E402
from blur_imu_ros.training.torch_solver import solve_motion  # noqa: E402


def _random_system(rng: np.random.Generator, h: int = 28, w: int = 40):
    intr = Intrinsics(rng.uniform(20, 60), rng.uniform(20, 60), rng.uniform(15, 25), rng.uniform(10, 18))
    depth = rng.uniform(0.5, 8.0, (h, w))
    motion = np.concatenate([rng.normal(0, 0.02, 3), rng.normal(0, 0.05, 3)])
    flow = flow_from_motion(depth, intr, motion[:3], motion[3:]) + rng.normal(0, 0.3, (2, h, w))
    return intr, depth, flow, motion


def test_torch_and_numpy_solvers_agree_on_random_noisy_systems() -> None:
    rng = np.random.default_rng(3)
    for _ in range(10):
        intr, depth, flow, _ = _random_system(rng)
        ref = solve_motion_field(flow, depth, intr, border_crop=0.0, motion_model="linear").vector
        got = solve_motion(
            torch.from_numpy(flow)[None],
            torch.from_numpy(depth)[None],
            torch.tensor([[intr.fx, intr.fy, intr.cx, intr.cy]], dtype=torch.float64),
            torch.ones(1, *depth.shape, dtype=torch.float64),
        )[0].numpy()
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-9)


def test_torch_solver_orients_per_pixel_signs_with_the_given_motion() -> None:
    rng = np.random.default_rng(4)
    intr, depth, _, motion = _random_system(rng)
    clean = flow_from_motion(depth, intr, motion[:3], motion[3:])
    signs = rng.choice([-1.0, 1.0], depth.shape)
    got = solve_motion(
        torch.from_numpy(clean * signs)[None],
        torch.from_numpy(depth)[None],
        torch.tensor([[intr.fx, intr.fy, intr.cx, intr.cy]], dtype=torch.float64),
        torch.ones(1, *depth.shape, dtype=torch.float64),
        orient_with=torch.from_numpy(-motion)[None],
    )[0].numpy()
    np.testing.assert_allclose(got, -motion, rtol=1e-6, atol=1e-9)


def test_torch_solver_passes_gradients_to_flow_and_depth() -> None:
    rng = np.random.default_rng(5)
    intr, depth, flow, motion = _random_system(rng)
    f = torch.from_numpy(flow)[None].requires_grad_()
    d = torch.from_numpy(depth)[None].requires_grad_()
    x = solve_motion(
        f,
        d,
        torch.tensor([[intr.fx, intr.fy, intr.cx, intr.cy]], dtype=torch.float64),
        torch.ones(1, *depth.shape, dtype=torch.float64),
    )
    (x - torch.from_numpy(motion)).abs().sum().backward()
    assert float(f.grad.abs().sum()) > 0 and float(d.grad.abs().sum()) > 0
