"""The estimator and node targets, checked against a benchmark run's figures."""

from __future__ import annotations

import numpy as np

from .document import Report
from .methods import OWN_MODEL, ROTATING, TRANSLATING, VO_METHOD, ZERO_METHOD

WARM_FRAMES = 1000  # frames sent after which the node's memory counts as settled (the memory target's base)


def _row(rows: list[dict], method: str) -> dict | None:
    """The measured row of that method (its exact name), None where the table has none."""
    return next((r for r in rows if r["method"] == method and r.get("angular") and r.get("accuracy", True)), None)


def _axes(values: list[float]) -> str:
    return " / ".join(f"{v:.3f}" for v in values)


def _memory_line(m: dict) -> str:
    """The memory target: RSS at the end of the long run against RSS once the node has settled, i.e. at the
    first sample from WARM_FRAMES frames on (after 100 frames at 120 Hz the second inference thread may not
    have allocated yet: 135 against 195 MiB in two runs of one file); after 100 frames where the run is
    shorter. '' without a figure."""
    series = {int(k): float(v) for k, v in m.get("rss_series", {}).items()}
    settled = min((k for k in series if k >= WARM_FRAMES), default=None)
    frames, base = (settled, series[settled]) if settled is not None else (100, m["rss_100_mib"])
    if base != base:
        return ""
    growth = m["rss_end_mib"] / base - 1
    early = "" if frames == 100 else f"; {m['rss_100_mib']:.1f} MiB after 100"
    return (
        f"- memory: RSS after {m['sent']} frames {m['rss_end_mib']:.1f} MiB vs {base:.1f} MiB after {frames} "
        f"({growth:+.1%}{early}): within 5 %: **{'yes' if abs(growth) <= 0.05 else 'no'}**"
    )


def _direction_and_scale(linear: dict) -> str:
    """Where v misses: whether its direction or its scale is off (median angle to the truth and |v| over the
    truth's), '' where the run did not record them."""
    angle, scale = linear.get("direction_error_deg"), linear.get("magnitude_ratio")
    if angle is None or scale is None:
        return ""
    return f" (direction {angle:.0f} deg off, |v| {scale:.2f} x the truth's: medians)"


HEAVY_BLUR_PX = 20.0  # median blur from which the fused estimator should be ahead of `frames` and of VO


def _heavy_blur_line(preset: str, points: list[dict]) -> str:
    """The heavy-blur target over one sweep preset's cells (median blur >= HEAVY_BLUR_PX): `fused` ω RMSE
    below both `frames` and classical VO in every such cell; '' without such a cell or a model."""
    cells = [p for p in points if p["blur_px"] >= HEAVY_BLUR_PX and np.isfinite(p["model"].get("fused", np.nan))]
    if not cells:
        return ""
    over_frames = sum(p["model"]["fused"] < p["model"]["frames"] for p in cells)
    over_vo = sum(p["model"]["fused"] < p["vo"] for p in cells)
    ok = "yes" if over_frames == over_vo == len(cells) else "no"
    return (
        f"- sweep {preset}, cells with >= {HEAVY_BLUR_PX:g} px median blur: fused ahead of frames in "
        f"{over_frames} / {len(cells)}, of VO in {over_vo} / {len(cells)} (every cell: **{ok}**)"
    )


def targets_section(report: Report) -> None:
    """The estimator targets, checked against this run's figures (only where the run measured them).

    Per source (each recorded bag, the rendered set pooled, and each of its sequences): the fused
    estimator's ω RMSE per axis <= 0.10 x zero velocity where the camera rotates (zero-velocity ω RMSE norm
    >= ROTATING) and <= 1.1 x classical VO; v RMSE <= 0.5 x zero velocity where it translates
    (zero-velocity v RMSE norm >= TRANSLATING) with the network's depth, and <= 0.1 x with the rendered
    depth as a measured depth (the GT depth row); the direction right on >= 99 % of the frames whose
    dominant angular component exceeds 1 rad/s. A v that misses also says whether its direction or its scale is
    off (AxisMetrics.direction_error_deg, magnitude_ratio). Per exposure-sweep preset: fused ahead of `frames` and VO
    wherever the median blur is heavy.
    """
    lines = []
    data = report.data
    for name, rows in data.get("accuracy", {}).items():
        if not isinstance(rows, list):
            continue
        fused = _row(rows, f"{OWN_MODEL}, estimator fused")
        measured = _row(rows, f"{OWN_MODEL}, estimator fused, GT depth")
        vo, zero = _row(rows, VO_METHOD), _row(rows, ZERO_METHOD)
        if fused is None or zero is None:
            continue
        parts = []
        if zero["angular"]["rmse_norm"] >= ROTATING:
            ratio = np.array(fused["angular"]["rmse"]) / np.array(zero["angular"]["rmse"])
            parts.append(f"ω/zero {_axes(ratio)} (<= 0.10: **{'yes' if (ratio <= 0.10).all() else 'no'}**)")
            if vo is not None:
                to_vo = np.array(fused["angular"]["rmse"]) / np.array(vo["angular"]["rmse"])
                parts.append(f"ω/VO {_axes(to_vo)} (<= 1.1: **{'yes' if (to_vo <= 1.1).all() else 'no'}**)")
        if fused.get("linear") and zero.get("linear") and zero["linear"]["rmse_norm"] >= TRANSLATING:
            ratio = np.array(fused["linear"]["rmse"]) / np.array(zero["linear"]["rmse"])
            ok = (ratio <= 0.5).all()
            why = "" if ok else _direction_and_scale(fused["linear"])
            parts.append(f"v/zero {_axes(ratio)} (<= 0.5: **{'yes' if ok else 'no'}**){why}")
            if measured is not None:
                ratio = np.array(measured["linear"]["rmse"]) / np.array(zero["linear"]["rmse"])
                met = "yes" if (ratio <= 0.1).all() else "no"
                why = "" if met == "yes" else _direction_and_scale(measured["linear"])
                parts.append(f"v/zero with the rendered depth {_axes(ratio)} (<= 0.1: **{met}**){why}")
        fast = fused.get("fast_turns")
        if fast and fast["sign_compared"]:
            share, ok = fast["sign_accuracy"], "yes" if fast["sign_accuracy"] >= 0.99 else "no"
            frames = f"{fast['sign_compared']} frames over {fast['sign_min_magnitude']:g} rad/s"
            parts.append(f"direction {share:.1%} of {frames} (>= 99 %: **{ok}**)")
        if parts:
            lines.append(f"- {name}, estimator fused: " + "; ".join(parts))
    for preset, points in data.get("sweep", {}).items():
        line = _heavy_blur_line(preset, points)
        if line:
            lines.append(line)
    dds = data.get("dds")
    if dds:
        best = max(
            (r for r in dds["rates"] if r["output_hz"] == r["output_hz"]), key=lambda r: r["output_hz"], default=None
        )
        if best is not None:
            growing = best["last_quarter_p50_ms"] > 1.5 * best["first_quarter_p50_ms"]
            lines.append(
                f"- DDS: best sustained output {best['output_hz']:.1f} Hz (input {best['rate']:g} Hz), "
                f">= 60 Hz: **{'yes' if best['output_hz'] >= 60 else 'no'}**; latency p50 first -> last "
                f"quarter {best['first_quarter_p50_ms']:.0f} -> {best['last_quarter_p50_ms']:.0f} ms "
                f"(growing backlog: **{'yes' if growing else 'no'}**)"
            )
        line = _memory_line(dds["memory"])
        if line:
            lines.append(line)
    if lines:
        report.add("## Targets", "\n".join(lines))


__all__ = ["targets_section"]
