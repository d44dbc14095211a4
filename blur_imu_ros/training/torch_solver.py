"""Differentiable motion-field least squares in torch (the equations of blur_imu_ros.solver).

x = [t_x, t_y, t_z, th_x, th_y, th_z] is the camera's motion over the exposure in its
optical frame at shutter open; flow in px of the grid the intrinsics describe.
"""

from __future__ import annotations

import torch


def motion_field_matrix(intrinsics: torch.Tensor, inv_depth: torch.Tensor) -> torch.Tensor:
    """A (B,h,w,2,6) of the linearised motion field on a grid.

    intrinsics (B,4) = fx, fy, cx, cy at the grid's resolution; inv_depth (B,h,w) 1/m.
    """
    b, h, w = inv_depth.shape
    fx, fy, cx, cy = (intrinsics[:, i].view(b, 1, 1) for i in range(4))
    vs = torch.arange(h, dtype=inv_depth.dtype, device=inv_depth.device).view(1, h, 1)
    us = torch.arange(w, dtype=inv_depth.dtype, device=inv_depth.device).view(1, 1, w)
    x = ((us - cx) / fx).expand(b, h, w)
    y = ((vs - cy) / fy).expand(b, h, w)
    zero = torch.zeros_like(x)
    row_u = torch.stack([-inv_depth, zero, x * inv_depth, x * y, -(1 + x * x), y], dim=-1) * fx.unsqueeze(-1)
    row_v = torch.stack([zero, -inv_depth, y * inv_depth, 1 + y * y, -x * y, -x], dim=-1) * fy.unsqueeze(-1)
    return torch.stack([row_u, row_v], dim=-2)


def solve_motion(
    flow: torch.Tensor,
    depth: torch.Tensor,
    intrinsics: torch.Tensor,
    weights: torch.Tensor,
    orient_with: torch.Tensor | None = None,
    damping: float = 1e-9,
) -> torch.Tensor:
    """Weighted least-squares motion (B,6) from flow (B,2,h,w) px and depth (B,h,w) m.

    weights (B,h,w) >= 0. With ``orient_with`` (B,6), a motion whose sign is trusted (the
    ground truth in training), each pixel's flow is first flipped to agree with that
    motion's flow: the orientation step for ``flow_sign: per_pixel`` networks.
    """
    a = motion_field_matrix(intrinsics, 1.0 / depth.clamp_min(1e-3))  # (B,h,w,2,6)
    f = flow.permute(0, 2, 3, 1)  # (B,h,w,2)
    if orient_with is not None:
        model_flow = torch.einsum("bhwkj,bj->bhwk", a, orient_with)
        sign = torch.where((f * model_flow).sum(-1, keepdim=True) >= 0, 1.0, -1.0)
        f = f * sign.detach()
    a = a.reshape(a.shape[0], -1, 6)  # (B, 2N, 6)
    wts = weights.unsqueeze(-1).expand(*weights.shape, 2).reshape(a.shape[0], -1)
    bvec = f.reshape(a.shape[0], -1)
    ata = torch.einsum("bni,bn,bnj->bij", a, wts, a)
    atb = torch.einsum("bni,bn,bn->bi", a, wts, bvec)
    eye = torch.eye(6, dtype=a.dtype, device=a.device)
    scale = ata.diagonal(dim1=-2, dim2=-1).mean(-1).view(-1, 1, 1)
    return torch.linalg.solve(ata + damping * scale * eye, atb.unsqueeze(-1))[..., 0]
