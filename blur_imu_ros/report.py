"""Report folder of a replay: metrics.json, timeseries.png (paper Fig. 4), error_cdf.png (Fig. 5), summary.md.

Plots use matplotlib's Agg backend (no display needed). Velocities are plotted in the estimates' output
frame (the camera optical frame unless ``output_frame_rotation`` is set), in rad/s and m/s.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .evaluation import Comparison, Evaluation

AXES = ("x", "y", "z")
METRICS_FILE = "metrics.json"
TIMESERIES_FILE = "timeseries.png"
CDF_FILE = "error_cdf.png"
SUMMARY_FILE = "summary.md"


def agg_pyplot() -> Any:
    """matplotlib.pyplot on the Agg backend (no display), imported and set up when a figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _clean(value: Any) -> Any:
    """JSON-safe copy: numpy scalars/arrays to Python, non-finite floats to None."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def write_metrics(path: Path, metrics: dict[str, Any]) -> None:
    """metrics.json, written to a temporary file first so a reader never sees half a file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_clean(metrics), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def plot_timeseries(
    path: Path,
    stamps: np.ndarray,
    angular: np.ndarray,
    linear: np.ndarray,
    evaluation: Evaluation | None,
    ambiguous: np.ndarray | None = None,
    title: str = "",
) -> None:
    """Six panels (omega x y z over v x y z) of estimates and ground truth against time since the first estimate."""
    plt = agg_pyplot()
    t0 = float(stamps[0]) if len(stamps) else 0.0
    fig, axes = plt.subplots(2, 3, figsize=(15, 6.5), sharex=True)
    rows = (
        ("\u03c9", "rad/s", angular, evaluation.angular if evaluation else None),
        ("v", "m/s", linear, evaluation.linear if evaluation else None),
    )
    amb = np.zeros(len(stamps), dtype=bool) if ambiguous is None else np.asarray(ambiguous, dtype=bool)
    for r, (symbol, unit, est, comp) in enumerate(rows):
        for a, axis in enumerate(AXES):
            ax = axes[r, a]
            if comp is not None and comp.covered.any():
                ax.plot(comp.stamps - t0, comp.truth[:, a], color="black", lw=1.2, label="ground truth")
            ax.plot(stamps - t0, est[:, a], color="tab:blue", lw=0.9, marker=".", ms=3, label="estimate")
            if amb.any():
                ax.plot(
                    stamps[amb] - t0,
                    est[amb, a],
                    ls="none",
                    marker="x",
                    ms=5,
                    color="tab:red",
                    label="direction ambiguous",
                )
            _fit_ylim(ax, est[:, a], comp.truth[comp.covered, a] if comp is not None else np.zeros(0))
            ax.set_title(f"{symbol}_{axis}")
            ax.set_ylabel(unit)
            ax.grid(alpha=0.3)
            if r == 1:
                ax.set_xlabel("time (s)")
    axes[0, 0].legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fit_ylim(ax: Any, estimate: np.ndarray, truth: np.ndarray) -> None:
    """Y range over the ground truth and the central 96 % of the estimates, so a few outliers do not flatten
    the curves (they are drawn at the edge of the panel)."""
    values = [truth] if truth.size else []
    if estimate.size:
        values.append(np.percentile(estimate, [2, 98]))
    if not values:
        return
    lo, hi = float(min(v.min() for v in values)), float(max(v.max() for v in values))
    pad = 0.1 * (hi - lo) if hi > lo else 0.1 * max(abs(hi), 1e-3)
    ax.set_ylim(lo - pad, hi + pad)
    low, high = estimate < lo - pad, estimate > hi + pad
    if low.any() or high.any():
        ax.annotate(
            f"{int(low.sum() + high.sum())} outside",
            xy=(0.99, 0.02),
            xycoords="axes fraction",
            ha="right",
            fontsize=7,
            color="tab:red",
        )


def _cdf(ax: Any, comp: Comparison | None, unit: str, what: str) -> None:
    if comp is None or not comp.covered.any():
        ax.text(0.5, 0.5, f"no {what} ground truth", ha="center", va="center", transform=ax.transAxes)
    else:
        err = np.sort(comp.error_norm)
        frac = np.arange(1, err.size + 1) / err.size
        ax.step(err, frac, where="post", color="tab:blue", label="estimate")
        zero = np.sort(np.linalg.norm(comp.truth[comp.covered], axis=1))
        ax.step(zero, frac, where="post", color="gray", ls="--", label="zero-velocity baseline")
        ax.legend(loc="lower right", fontsize=8)
        ax.set_xlim(0, 1.05 * max(float(np.percentile(err, 99)), float(np.percentile(zero, 99)), 1e-6))
    ax.set_ylim(0, 1.02)
    ax.set_xlabel(f"{what} error norm ({unit})")
    ax.set_ylabel("fraction of estimates")
    ax.grid(alpha=0.3)


def plot_error_cdf(path: Path, evaluation: Evaluation | None, title: str = "") -> None:
    """Cumulative distribution of the translational (left) and rotational (right) error norms."""
    plt = agg_pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    _cdf(axes[0], evaluation.linear if evaluation else None, "m/s", "translational")
    _cdf(axes[1], evaluation.angular if evaluation else None, "rad/s", "rotational")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(values: Any, digits: int = 3) -> str:
    if values is None:
        return "-"
    if isinstance(values, list | tuple):
        return " / ".join(_fmt(v, digits) for v in values)
    return f"{values:.{digits}f}" if isinstance(values, float) else str(values)


def error_table(metrics: dict[str, Any]) -> str:
    """The per-axis error table (markdown) of a metrics dict: RMSE, zero-velocity baseline, ratio, signs."""
    lines = [
        "| quantity | RMSE x / y / z | zero-velocity RMSE x / y / z | ratio x / y / z | sign accuracy "
        "| median / p90 error norm | compared |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, name, unit in (("angular", "\u03c9", "rad/s"), ("linear", "v", "m/s")):
        m = metrics.get(key)
        if not m:
            lines.append(f"| {name} ({unit}) | no ground truth | | | | | 0 |")
            continue
        lines.append(
            f"| {name} ({unit}) | {_fmt(m['rmse'])} | {_fmt(m['rmse_zero_velocity'])} | {_fmt(m['rmse_ratio'], 2)} "
            f"| {_fmt(m['sign_accuracy'])} ({m['sign_compared']}) "
            f"| {_fmt(m['median_error_norm'])} / {_fmt(m['p90_error_norm'])} | {m['compared']} |"
        )
    return "\n".join(lines)


def summary_markdown(metrics: dict[str, Any]) -> str:
    """summary.md: what was replayed, how fast, and the error table."""
    lines = [f"# blur_imu_ros replay: {metrics.get('input', '')}", ""]
    if metrics.get("status", "complete") != "complete":
        lines += [f"**Incomplete run ({metrics['status']}):** {metrics.get('error') or 'interrupted'}", ""]
    facts = [
        ("image topic", metrics.get("image_topic")),
        ("frames in", metrics.get("frames_in")),
        ("estimates out", metrics.get("estimates_out")),
        ("ambiguous directions", metrics.get("ambiguous")),
        ("exposure time (s)", metrics.get("exposure_time")),
        ("replay rate (frames/s)", _fmt(metrics.get("fps"), 1)),
        ("model", metrics.get("model")),
    ]
    lines += [f"- {k}: {v}" for k, v in facts if v is not None]
    lines += [
        "",
        error_table(metrics),
        "",
        f"Plots: [{TIMESERIES_FILE}]({TIMESERIES_FILE}), [{CDF_FILE}]({CDF_FILE})",
        "",
    ]
    return "\n".join(lines)


def write_report(
    folder: Path,
    metrics: dict[str, Any],
    stamps: np.ndarray,
    angular: np.ndarray,
    linear: np.ndarray,
    evaluation: Evaluation | None,
    ambiguous: np.ndarray | None = None,
) -> list[Path]:
    """Write the report folder; returns the files written. Plots are skipped when there is no estimate."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    title = str(metrics.get("input", ""))
    if len(stamps):
        plot_timeseries(folder / TIMESERIES_FILE, stamps, angular, linear, evaluation, ambiguous, title)
        plot_error_cdf(folder / CDF_FILE, evaluation, title)
        written += [folder / TIMESERIES_FILE, folder / CDF_FILE]
    (folder / SUMMARY_FILE).write_text(summary_markdown(metrics))
    write_metrics(folder / METRICS_FILE, metrics)
    return [*written, folder / SUMMARY_FILE, folder / METRICS_FILE]


__all__ = [
    "agg_pyplot",
    "error_table",
    "plot_error_cdf",
    "plot_timeseries",
    "summary_markdown",
    "write_metrics",
    "write_report",
]
