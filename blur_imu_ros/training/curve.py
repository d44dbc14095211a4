"""``blur-imu-train-curve``: the training curve of one or more run folders (train_log.csv, val_log.csv).

Runs are drawn in the order given, so the figure shows the whole history of a shipped model: a run
resumed from another's checkpoint continues its steps, and a warm-started run (``init_from``), whose
steps count from 0 again, is drawn after the previous run's last step. Imports no torch.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from ..report import agg_pyplot

TRAIN_SERIES = (("orientation", "orientation CE"), ("length", "length CE"), ("depth", "log-depth L1"))
UNIFORM_ORIENTATION_CE = math.log(16)  # a uniform guess over 16 orientation bins


def read_log(path: Path) -> dict[str, list[float]]:
    """Columns of a training log CSV as floats (missing or empty cells: NaN)."""
    columns: dict[str, list[float]] = {}
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            for key, value in row.items():
                if key is None:
                    raise ValueError(f"{path}: a row has more cells than the header; the log is misaligned")
                columns.setdefault(key, []).append(float(value) if value not in (None, "") else math.nan)
    return columns


def step_offsets(steps: list[list[float]]) -> list[float]:
    """Offset per run that makes the runs' steps one history: 0 for a run that continues the previous
    one's count (resumed), the previous run's last step for a run that counts from 0 again (warm start)."""
    offsets, offset, last = [], 0.0, -math.inf  # last: the previous run's last step, in its own count
    for run in steps:
        if run and run[0] <= last:
            offset += last
        offsets.append(offset)
        last = run[-1] if run else last
    return offsets


def plot_runs(runs: list[Path], output: Path, title: str = "") -> None:
    """Losses (left) and validation flow EPE against the zero prediction (right) over all runs' steps."""
    plt = agg_pyplot()
    fig, (ax_loss, ax_val) = plt.subplots(1, 2, figsize=(11, 4))
    logs = [read_log(run / "train_log.csv") for run in runs]
    offsets = step_offsets([log["step"] for log in logs])
    for k, (run, train, offset) in enumerate(zip(runs, logs, offsets, strict=True)):
        train["step"] = [s + offset for s in train["step"]]
        for j, (key, label) in enumerate(TRAIN_SERIES):
            if key in train:
                ax_loss.plot(train["step"], train[key], color=f"C{j}", lw=0.8, label=label if k == 0 else None)
        val_path = run / "val_log.csv"
        if val_path.exists():
            val = read_log(val_path)
            val["step"] = [s + offset for s in val["step"]]
            ax_val.plot(val["step"], val["val_epe"], "o-", color="C0", ms=3, label="network" if k == 0 else None)
            zero_label = "zero prediction" if k == 0 else None
            ax_val.plot(val["step"], val["val_epe_zero"], "--", color="0.5", label=zero_label)
        if k > 0:
            start = train["step"][0]
            for ax in (ax_loss, ax_val):
                ax.axvline(start, color="0.8", lw=0.8)
            ax_loss.annotate(run.name, (start, ax_loss.get_ylim()[1]), fontsize=7, va="top")
    ax_loss.axhline(UNIFORM_ORIENTATION_CE, color="C0", ls=":", lw=0.8, label="uniform orientation (ln 16)")
    ax_loss.set(xlabel="step", ylabel="training loss (batch mean)", title=title or "training")
    ax_val.set(xlabel="step", ylabel="validation flow EPE (px, sign-invariant)", title="validation shards")
    for ax in (ax_loss, ax_val):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Plot the training curve of run folders (in training order).")
    parser.add_argument("runs", nargs="+", type=Path, help="run folders holding train_log.csv (and val_log.csv)")
    parser.add_argument("--output", type=Path, required=True, help="PNG to write")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    missing = [str(r) for r in args.runs if not (r / "train_log.csv").exists()]
    if missing:
        parser.error(f"no train_log.csv in {', '.join(missing)}: give the folders blur-imu-train wrote (out_dir)")
    try:
        plot_runs(args.runs, args.output, args.title)
    except ValueError as exc:
        print(f"blur-imu-train-curve: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
