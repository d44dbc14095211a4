"""Training targets and losses for BlurNet (torch).

All flow quantities are in pixels of the network input; the targets live on the
network's stride-4 output grid.
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from .network import NetConfig


def pool_to_grid(flow: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor, stride: int):
    """Average GT flow (B,2,H,W), depth (B,H,W) and validity over stride x stride cells.

    Returns flow (B,2,h,w) px, depth (B,h,w) m and the fraction of valid pixels (B,h,w).
    """
    v = valid.float().unsqueeze(1)
    count = F.avg_pool2d(v, stride)
    safe = count.clamp_min(1e-6)
    flow_g = F.avg_pool2d(flow * v, stride) / safe
    depth_g = F.avg_pool2d(depth.unsqueeze(1) * v, stride) / safe
    return flow_g, depth_g[:, 0], count[:, 0]


def length_target(length: torch.Tensor, config: NetConfig) -> torch.Tensor:
    """Two-hot distribution (B,Kl,h,w) over the log-spaced length bins."""
    k = config.length_bins
    lo, hi = math.log(config.min_length), math.log(config.max_length)
    pos = ((torch.log(length.clamp_min(1e-6)) - lo) / (hi - lo) * (k - 1)).clamp(0, k - 1)
    low = pos.floor().long().clamp(max=k - 1)
    high = (low + 1).clamp(max=k - 1)
    w_high = pos - low.float()
    target = torch.zeros(length.shape[0], k, *length.shape[1:], device=length.device)
    target.scatter_add_(1, low.unsqueeze(1), (1 - w_high).unsqueeze(1))
    target.scatter_add_(1, high.unsqueeze(1), w_high.unsqueeze(1))
    return target


def orientation_target(angle: torch.Tensor, config: NetConfig, sigma_bins: float = 1.0) -> torch.Tensor:
    """Soft circular distribution (B,Ko,h,w) over orientation bins; angle in rad (any sign)."""
    centres = config.orientation_centres().to(angle.device).view(1, -1, 1, 1)
    bin_width = math.pi / config.orientation_bins
    diff = torch.remainder(angle.unsqueeze(1) - centres + math.pi / 2, math.pi) - math.pi / 2
    logits = -0.5 * (diff / (sigma_bins * bin_width)) ** 2
    return torch.softmax(logits, dim=1)


def soft_cross_entropy(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-cell cross-entropy (B,h,w) of logits against a target distribution."""
    return -(target * F.log_softmax(logits, dim=1)).sum(1)


def sign_invariant_epe(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Per-cell end-point error (B,h,w) px, taking the closer of +gt and -gt."""
    return torch.minimum((pred - gt).norm(dim=1), (pred + gt).norm(dim=1))


def log_depth_spread(log_ratio: torch.Tensor, cells: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-sample variance (B,) of log(predicted / true depth) ``log_ratio`` (B,h,w) over the cells where
    ``cells`` (B,h,w, 0 or 1) is 1, and the number of those cells (B,): the depth's error after its best scale."""
    count = cells.sum(dim=(1, 2))
    mean = (log_ratio * cells).sum(dim=(1, 2)) / count.clamp_min(1.0)
    variance = (((log_ratio - mean[:, None, None]) ** 2) * cells).sum(dim=(1, 2)) / count.clamp_min(1.0)
    return variance, count


def blur_losses(
    orientation_logits: torch.Tensor,
    length_logits: torch.Tensor,
    log_depth: torch.Tensor,
    flow_pred: torch.Tensor,
    flow_gt: torch.Tensor,
    depth_gt: torch.Tensor,
    valid_fraction: torch.Tensor,
    config: NetConfig,
) -> dict[str, torch.Tensor]:
    """Classification losses on the blur, L1 log-depth, its scale-free part, and a sign-invariant EPE on the
    readout.

    ``depth_shape`` is the variance over each sample's cells of log(predicted / true depth), averaged over the
    samples with depth: zero for a depth map right up to one scale factor, so it weighs only the shape (which
    wall is nearer), where L1 log-depth is mostly the scale.
    """
    mask = (valid_fraction > 0.75).float()
    denom = mask.sum().clamp_min(1.0)
    length = flow_gt.norm(dim=1)
    angle = torch.atan2(flow_gt[:, 1], flow_gt[:, 0])
    # Orientation is undefined for (near) zero blur: weight it by the blur length.
    orient_weight = mask * (length / 1.5).clamp(0, 1)
    loss_orient = (soft_cross_entropy(orientation_logits, orientation_target(angle, config)) * orient_weight).sum()
    loss_orient = loss_orient / orient_weight.sum().clamp_min(1.0)
    loss_length = (soft_cross_entropy(length_logits, length_target(length, config)) * mask).sum() / denom
    depth_ok = mask * (depth_gt > 0).float()
    log_gt = torch.log(depth_gt.clamp_min(1e-3))
    log_ratio = log_depth[:, 0] - log_gt
    loss_depth = (log_ratio.abs() * depth_ok).sum() / depth_ok.sum().clamp_min(1.0)
    variance, cells = log_depth_spread(log_ratio, depth_ok)
    with_depth = (cells > 1).float()  # bootstrap crops carry no depth
    loss_shape = (variance * with_depth).sum() / with_depth.sum().clamp_min(1.0)
    epe = (sign_invariant_epe(flow_pred, flow_gt) * mask).sum() / denom
    return {"orientation": loss_orient, "length": loss_length, "depth": loss_depth, "depth_shape": loss_shape,
            "epe": epe}  # fmt: skip
