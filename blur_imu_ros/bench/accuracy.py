"""Accuracy side by side: per-axis RMSE, sign accuracy and speed of every method on each source, and the
exposure sweep that shows where the classical VO baseline breaks down as blur grows.

Scoring follows ``blur-imu-replay`` (blur_imu_ros.evaluation): estimates stamped at mid-exposure, ground
truth interpolated there, sign accuracy over frames whose dominant ground-truth component exceeds
EvaluationOptions' thresholds. A frame a method gave no estimate for counts as a zero-velocity estimate
(its failures are not hidden) and is counted in the "no estimate" column.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..evaluation import AxisMetrics, EvaluationOptions, axis_metrics, compare
from ..pipeline import ESTIMATORS, FlowDepthModel, PipelineConfig
from .methods import (
    GT_MAX_GAP,
    OWN_MODEL,
    ROTATING,
    TRANSLATING,
    VO_METHOD,
    ZERO_METHOD,
    MethodRun,
    oracle_run,
    pipeline_run,
    vo_run,
    zero_run,
)
from .recordings import Recording, rendered_recording
from .tables import DASH, axes, markdown_table, number, percent

EVALUATION = EvaluationOptions(max_gap=GT_MAX_GAP)
FAST_TURN = 1.0  # rad/s: the direction target counts frames whose dominant angular component exceeds this


@dataclass
class ModelEntry:
    """A flow + depth model row: model None with ``status`` saying why it is unavailable."""

    name: str
    model: FlowDepthModel | None
    accuracy: bool
    status: str = ""


@dataclass
class Score:
    """Pooled figures of one method over one or more recordings."""

    method: str
    angular: AxisMetrics | None
    linear: AxisMetrics | None
    frames: int
    failures: int
    seconds: float
    accuracy: bool
    detail: str
    fast_turns: AxisMetrics | None = None  # the angular metrics with the sign counted over FAST_TURN only

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else float("nan")

    @property
    def sign(self) -> tuple[float | None, int]:
        """Sign accuracy (angular where it has compared frames, else linear) and its frame count."""
        for m in (self.angular, self.linear):
            if m is not None and m.sign_accuracy is not None:
                return m.sign_accuracy, m.sign_compared
        return None, 0

    def to_dict(self) -> dict:
        return {"method": self.method, "frames": self.frames, "no_estimate": self.failures, "fps": self.fps,
                "accuracy": self.accuracy, "detail": self.detail,
                "angular": self.angular.to_dict() if self.angular and self.accuracy else None,
                "linear": self.linear.to_dict() if self.linear and self.accuracy else None,
                "fast_turns": self.fast_turns.to_dict() if self.fast_turns and self.accuracy else None}  # fmt: skip


def score(recordings: list[Recording], runs: list[MethodRun]) -> Score:
    """Metrics of one method's runs (one per recording), pooled over the recordings' covered frames."""
    parts: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {"angular": ([], []), "linear": ([], [])}
    for rec, run in zip(recordings, runs, strict=True):
        stamps = rec.mid_stamps
        for key in parts:
            truth = getattr(rec.truth, key)
            if truth is None:
                continue
            estimate = np.nan_to_num(getattr(run, key), nan=0.0)
            c = compare(stamps, estimate, truth, EVALUATION.max_gap, 0.0)
            parts[key][0].append(c.estimate[c.covered])
            parts[key][1].append(c.truth[c.covered])
    sign_min = {"angular": EVALUATION.sign_min_angular, "linear": EVALUATION.sign_min_linear}
    pooled = {key: (np.concatenate(est), np.concatenate(gt)) for key, (est, gt) in parts.items() if est}
    metrics = {key: axis_metrics(*pooled[key], sign_min[key]) if key in pooled and len(pooled[key][0]) else None
               for key in parts}  # fmt: skip
    fast = axis_metrics(*pooled["angular"], FAST_TURN) if metrics["angular"] else None
    first = runs[0]
    detail = ""
    if first.pair_models is not None:
        pairs = {key: sum(r.pair_models[key] for r in runs if r.pair_models is not None) for key in first.pair_models}
        detail = f"pairs: {pairs['essential']} essential, {pairs['rotation']} rotation-only, {pairs['failed']} failed"
    return Score(
        first.method,
        metrics["angular"],
        metrics["linear"],
        sum(r.frames for r in runs),
        sum(r.failures for r in runs),
        sum(r.seconds for r in runs),
        first.accuracy,
        detail,
        fast,
    )


def score_row(s: Score) -> list[str]:
    sign, n = s.sign
    if not s.accuracy:
        return [
            s.method,
            "(random weights)",
            "(random weights)",
            DASH,
            number(s.fps),
            f"{s.failures}/{s.frames}",
            s.detail,
        ]
    return [
        s.method,
        axes(None if s.angular is None else s.angular.rmse),
        axes(None if s.linear is None else s.linear.rmse),
        DASH if s.method == ZERO_METHOD or sign is None else f"{percent(sign)} (n={n})",
        number(s.fps),
        f"{s.failures}/{s.frames}",
        s.detail,
    ]


HEADERS = ["method", "ω RMSE x / y / z (rad/s)", "v RMSE x / y / z (m/s)", "sign accuracy", "frames/s",
           "no estimate", "note"]  # fmt: skip


@dataclass
class MethodRuns:
    """One method's runs on a list of recordings, one each; detail: the note of its rows (None: the score's)."""

    runs: list[MethodRun]
    detail: str | None = None


def run_methods(
    recordings: list[Recording],
    models: list[ModelEntry],
    config: PipelineConfig | None = None,
    progress: Callable[[str], None] = lambda _: None,
) -> list[MethodRuns | tuple[str, str]]:
    """Every method run on each recording, in table order; (name, reason) where a model is unavailable."""
    out: list[MethodRuns | tuple[str, str]] = []
    for entry in models:
        if entry.model is None:
            out.append((entry.name, entry.status))
            continue
        for estimator in ESTIMATORS if entry.accuracy else ("blur",):
            name = f"{entry.name}, estimator {estimator}"
            progress(name)
            cfg = dataclasses.replace(config or PipelineConfig(), estimator=estimator)
            runs = [pipeline_run(name, r, entry.model, cfg, entry.accuracy) for r in recordings]
            out.append(MethodRuns(runs, entry.status))
        if entry.accuracy and all(r.oracle for r in recordings):
            # the default estimator with the rendered depth as a measured depth: does the depth or the solve
            # limit its translation?
            name = f"{entry.name}, estimator {ESTIMATORS[0]}, GT depth"
            progress(name)
            cfg = dataclasses.replace(config or PipelineConfig(), estimator=ESTIMATORS[0])
            runs = [pipeline_run(name, r, entry.model, cfg, true_depth=True) for r in recordings]
            out.append(MethodRuns(runs, "the rendered depth as the depth input"))
    progress("classical VO")
    out.append(MethodRuns([vo_run(r) for r in recordings]))
    out.append(MethodRuns([zero_run(r) for r in recordings]))
    if all(r.oracle for r in recordings):
        progress("oracle")
        out.append(MethodRuns([oracle_run(r, config) for r in recordings]))
    else:
        out.append(("oracle (GT flow + depth)", "unavailable: no ground-truth flow and depth of these images"))
    return out


def score_methods(
    recordings: list[Recording], table: list[MethodRuns | tuple[str, str]], which: list[int] | None = None
) -> list[Score | tuple[str, str]]:
    """The rows of a run_methods table, each method pooled over the recordings at the indices ``which``
    (default: all of them)."""
    picked = list(range(len(recordings))) if which is None else which
    out: list[Score | tuple[str, str]] = []
    for entry in table:
        if isinstance(entry, tuple):
            out.append(entry)
            continue
        s = score([recordings[i] for i in picked], [entry.runs[i] for i in picked])
        if entry.detail is not None:
            s.detail = entry.detail
        out.append(s)
    return out


def compare_methods(
    recordings: list[Recording],
    models: list[ModelEntry],
    config: PipelineConfig | None = None,
    progress: Callable[[str], None] = lambda _: None,
) -> list[Score | tuple[str, str]]:
    """All methods on the recordings, pooled over them, in table order; (name, reason) where a model is
    unavailable."""
    return score_methods(recordings, run_methods(recordings, models, config, progress))


def accuracy_table(rows: list[Score | tuple[str, str]]) -> str:
    """The table of one source; an unavailable row's reason is cut at its first ';' (the full text is in JSON)."""
    body = [
        score_row(r) if isinstance(r, Score) else [r[0], DASH, DASH, DASH, DASH, DASH, r[1].split(";")[0]] for r in rows
    ]
    return markdown_table(HEADERS, body)


SEQUENCE_COLUMNS = (  # (header, method, quantity) of the per-sequence table: ratios to zero velocity
    ("fused ω", f"{OWN_MODEL}, estimator fused", "angular"),
    ("frames ω", f"{OWN_MODEL}, estimator frames", "angular"),
    ("VO ω", VO_METHOD, "angular"),
    ("fused v", f"{OWN_MODEL}, estimator fused", "linear"),
    ("frames v", f"{OWN_MODEL}, estimator frames", "linear"),
    ("fused v, GT depth", f"{OWN_MODEL}, estimator fused, GT depth", "linear"),
)


def sequence_table(per_sequence: dict[str, list[Score | tuple[str, str]]]) -> str:
    """One row per source: the ratios x / y / z of RMSE to zero velocity's of SEQUENCE_COLUMNS' methods, ω
    where the source rotates (zero velocity's ω RMSE norm >= ROTATING) and v where it translates (>=
    TRANSLATING); a dash elsewhere, or where the method did not run."""
    body = []
    for name, rows in per_sequence.items():
        scores = {r.method: r for r in rows if isinstance(r, Score) and r.accuracy}
        zero = scores[ZERO_METHOD]
        moving = {"angular": zero.angular is not None and zero.angular.rmse_norm >= ROTATING,
                  "linear": zero.linear is not None and zero.linear.rmse_norm >= TRANSLATING}  # fmt: skip
        cells = [name, axes(None if zero.angular is None else zero.angular.rmse),
                 axes(None if zero.linear is None else zero.linear.rmse)]  # fmt: skip
        for _, method, quantity in SEQUENCE_COLUMNS:
            metrics = getattr(scores[method], quantity) if method in scores else None
            cells.append(axes(metrics.rmse_ratio if metrics is not None and moving[quantity] else None))
        body.append(cells)
    headers = ["sequence", "zero velocity ω RMSE (rad/s)", "zero velocity v RMSE (m/s)"]
    return markdown_table(headers + [f"{h} / zero" for h, _, _ in SEQUENCE_COLUMNS], body)


def rows_to_dict(rows: list[Score | tuple[str, str]]) -> list[dict]:
    return [r.to_dict() if isinstance(r, Score) else {"method": r[0], "unavailable": r[1]} for r in rows]


# ---------------------------------------------------------------- exposure sweep
@dataclass
class SweepPoint:
    """ω RMSE (norm, rad/s) of each method at one exposure time; NaN where a method is unavailable."""

    exposure: float  # s
    blur_px: float  # median GT flow length over the exposure (px of the rendered frames)
    vo: float
    vo_failures: int
    model: dict[str, float]  # by estimator
    oracle: float
    frames: int


def blur_length(recordings: list[Recording]) -> float:
    """Median length (px) of the ground-truth flow across the exposure, over valid pixels of all frames."""
    lengths = [
        np.linalg.norm(np.nan_to_num(f.sample.flow_fw), axis=0)[f.sample.valid]
        for r in recordings
        for f in r.sequence.frames
    ]
    return float(np.median(np.concatenate(lengths)))


def sweep_rate(exposure: float) -> float:
    """Frame rate (Hz) of the sweep at one exposure: 30 Hz, or 15 Hz where the exposure outlasts 30 Hz's interval."""
    return 30.0 if exposure < 0.9 / 30.0 else 15.0


def exposure_sweep(
    exposures: list[float],
    seeds: list[int],
    frames: int,
    height: int,
    width: int,
    preset: str,
    model: FlowDepthModel | None,
    config: PipelineConfig | None = None,
    progress: Callable[[str], None] = lambda _: None,
) -> list[SweepPoint]:
    """Render the same motion (seeds, preset, camera) at each exposure time (at sweep_rate's frame rate) and score
    VO, the model's three estimators and the oracle."""
    points = []
    for tau in exposures:
        progress(f"exposure {tau * 1e3:g} ms")
        fps = sweep_rate(tau)
        recs = [rendered_recording(seed, preset, frames, height, width, exposure_time=tau, fps=fps) for seed in seeds]
        vo = score(recs, [vo_run(r) for r in recs])
        oracle = score(recs, [oracle_run(r, config) for r in recs])

        def norm(s: Score | None) -> float:
            return float("nan") if s is None or s.angular is None else s.angular.rmse_norm

        net = {}
        for estimator in ESTIMATORS:
            cfg = dataclasses.replace(config or PipelineConfig(), estimator=estimator)
            runs = [pipeline_run(estimator, r, model, cfg) for r in recs] if model is not None else None
            net[estimator] = norm(score(recs, runs)) if runs is not None else float("nan")
        points.append(SweepPoint(tau, blur_length(recs), norm(vo), vo.failures, net, norm(oracle), vo.frames))
    return points


def crossover(points: list[SweepPoint], estimator: str, other: str) -> str:
    """Where ``estimator`` overtakes ``other`` ("vo" or an estimator) on ω RMSE, in words."""

    def of(p: SweepPoint, name: str) -> float:
        return p.vo if name == "vo" else p.model[name]

    usable = [p for p in points if np.isfinite(of(p, estimator)) and np.isfinite(of(p, other))]
    label = "VO" if other == "vo" else f"'{other}'"
    if not usable:
        return f"no model: no crossover of '{estimator}' and {label} to report"
    ahead = [of(p, estimator) < of(p, other) for p in usable]
    if all(ahead):
        return f"'{estimator}' is ahead of {label} at every exposure tried ({usable[0].exposure * 1e3:g} ms and up)"
    if not any(ahead):
        return f"{label} is ahead of '{estimator}' at every exposure tried (up to {usable[-1].exposure * 1e3:g} ms)"
    first = next(p for p, a in zip(usable, ahead, strict=True) if a)
    stays = all(ahead[usable.index(first) :])
    return f"'{estimator}' overtakes {label} at {first.exposure * 1e3:g} ms (median blur {first.blur_px:.1f} px)" + (
        "" if stays else "; the lead changes again at longer exposures"
    )


def sweep_table(points: list[SweepPoint]) -> str:
    rows = []
    for p in points:
        best = min([("VO", p.vo)] + [(e, p.model[e]) for e in ESTIMATORS if np.isfinite(p.model[e])],
                   key=lambda kv: kv[1])  # fmt: skip
        rows.append(
            [
                f"{p.exposure * 1e3:g}",
                number(p.blur_px),
                number(p.vo, 3),
                f"{p.vo_failures}/{p.frames}",
                *(number(p.model[e], 3) for e in ESTIMATORS),
                number(p.oracle, 3),
                best[0],
            ]
        )
    return markdown_table(
        [
            "exposure (ms)",
            "median blur (px)",
            "VO ω RMSE (rad/s)",
            "VO no estimate",
            *(f"{e} ω RMSE (rad/s)" for e in ESTIMATORS),
            "oracle (blur, GT flow + depth)",
            "best",
        ],
        rows,
    )
