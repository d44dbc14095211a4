"""blur-imu-bench's scoring, bag loading, stage timing and options (fast pieces; no benchmark is run)."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from node_harness import INTRINSICS, KnownMotionModel, texture

import blur_imu_ros.pipeline as pipeline_module
from blur_imu_ros.bench.accuracy import (
    MethodRuns,
    SweepPoint,
    crossover,
    score,
    score_methods,
    sequence_table,
    sweep_table,
)
from blur_imu_ros.bench.cli import build_parser
from blur_imu_ros.bench.methods import MethodRun, oracle_run, vo_run
from blur_imu_ros.bench.recordings import BagImage, Recording, load_bag, rendered_recording
from blur_imu_ros.bench.settings import settings_from
from blur_imu_ros.bench.stages import (
    BENCH_LENS,
    STAGES,
    back_and_forth,
    dense_fallback_costs,
    dense_fallback_table,
    resized_depths,
    stage_costs,
)
from blur_imu_ros.evaluation import GroundTruth, Series
from blur_imu_ros.synth.sequence import Frame, Sequence

DATA = Path(__file__).resolve().parent / "data"


def three_frames(angular: np.ndarray) -> Recording:
    """A 3-frame recording (30 Hz, 10 ms exposure) with the given (3,3) angular velocity ground truth."""
    frames = [Frame(1_000_000_000 + round(k * 1e9 / 30), BagImage(texture(k))) for k in range(3)]
    seq = Sequence(frames, INTRINSICS, 128, 96, 0.01, 30.0, 0, "test")
    mid = np.array([f.stamp_ns * 1e-9 + 0.005 for f in frames])
    truth = GroundTruth(Series.from_samples(mid, angular), Series.from_samples(mid, np.zeros((3, 3))))
    return Recording("three", seq, truth, False, "test")


def test_a_frame_without_estimate_scores_as_zero_velocity_and_is_counted():
    truth = np.array([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rec = three_frames(truth)
    estimate = np.array([[1.5, 0.0, 0.0], [np.nan, np.nan, np.nan], [0.0, -1.0, 0.0]])
    run = MethodRun("m", estimate, np.zeros((3, 3)), 0.5)
    s = score([rec], [run])
    assert s.failures == 1 and s.frames == 3 and s.fps == pytest.approx(6.0)
    # errors on x: 0.5, 2.0 (the missing frame as zero), 0
    assert s.angular.rmse[0] == pytest.approx(np.sqrt((0.25 + 4.0) / 3))
    assert s.angular.rmse[1] == pytest.approx(0.0)
    assert s.sign == (pytest.approx(2 / 3), 3)  # the zero estimate has no sign


def test_the_direction_target_counts_only_fast_turns():
    truth = np.array([[0.5, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, -1.5, 0.0]])
    estimate = np.array([[-0.5, 0.0, 0.0], [1.8, 0.0, 0.0], [0.0, 1.0, 0.0]])  # wrong at 0.5 and at -1.5 rad/s
    s = score([three_frames(truth)], [MethodRun("m", estimate, np.zeros((3, 3)), 1.0)])
    assert s.sign == (pytest.approx(1 / 3), 3)  # every frame over EvaluationOptions' 0.05 rad/s
    assert (s.fast_turns.sign_accuracy, s.fast_turns.sign_compared) == (0.5, 2)  # the two over 1 rad/s
    from blur_imu_ros.bench.document import Report
    from blur_imu_ros.bench.targets import targets_section

    report = Report(quick_run=True)
    row = s.to_dict()
    zero = dict(row, method="zero velocity")
    measured = dict(row, method="this project's model, estimator fused, GT depth")
    measured["linear"] = dict(row["linear"], rmse=[0.0, 0.0, 0.0])
    zero["linear"] = dict(row["linear"], rmse=[0.2, 0.2, 0.2], rmse_norm=0.35)
    zero["angular"] = dict(row["angular"], rmse=[1.0, 1.0, 1.0])
    fused = dict(row, method="this project's model, estimator fused")
    fused["linear"] = dict(row["linear"], rmse=[0.2, 0.3, 0.5], direction_error_deg=0.0, magnitude_ratio=2.0)
    report.data["accuracy"] = {"three": [fused, measured, zero]}
    targets_section(report)
    text = report.markdown()
    assert "direction 50.0% of 2 frames over 1 rad/s (>= 99 %: **no**)" in text
    assert "v/zero with the rendered depth 0.000 / 0.000 / 0.000 (<= 0.1: **yes**)" in text
    # v misses with the network's depth (RMSE 0.2-0.5 of zero's 0.2): the line says it is the scale
    assert (
        "v/zero 1.000 / 1.500 / 2.500 (<= 0.5: **no**) (direction 0 deg off, |v| 2.00 x the truth's: medians)" in text
    )


def test_the_targets_take_the_fused_row_by_its_name_wherever_the_table_puts_it():
    from blur_imu_ros.bench.document import Report
    from blur_imu_ros.bench.targets import targets_section

    def row(method: str, angular: list[float]) -> dict:
        return {"method": method, "angular": {"rmse": angular, "rmse_norm": float(np.linalg.norm(angular))}}

    report = Report(quick_run=True)
    report.data["accuracy"] = {"bag": [
        row("this project's model, estimator fused, GT depth", [0.01, 0.01, 0.01]),  # shares the fused row's prefix
        row("this project's model, estimator fused", [0.3, 0.2, 0.1]),
        row("classical VO (2-frame, GT scale)", [0.3, 0.2, 0.1]),
        row("zero velocity", [1.0, 1.0, 1.0]),
    ]}  # fmt: skip
    targets_section(report)
    text = report.markdown()
    assert "ω/zero 0.300 / 0.200 / 0.100 (<= 0.10: **no**)" in text
    assert "ω/VO 1.000 / 1.000 / 1.000 (<= 1.1: **yes**)" in text


def test_scores_pool_several_recordings():
    a = three_frames(np.tile([1.0, 0.0, 0.0], (3, 1)))
    b = three_frames(np.tile([0.0, 0.0, 2.0], (3, 1)))
    runs = [MethodRun("m", np.zeros((3, 3)), np.zeros((3, 3)), 1.0) for _ in range(2)]
    s = score([a, b], runs)
    assert s.angular.compared == 6
    np.testing.assert_allclose(s.angular.rmse, [np.sqrt(3 / 6), 0.0, np.sqrt(12 / 6)])


def test_each_sequence_scores_on_its_own_and_its_row_shows_only_the_motion_it_has():
    rotating = three_frames(np.tile([1.0, 0.0, 0.0], (3, 1)))
    still = three_frames(np.tile([0.02, 0.0, 0.0], (3, 1)))  # below the 0.1 rad/s at which ω targets apply
    fused = MethodRuns([MethodRun(n, np.tile(w, (3, 1)), np.zeros((3, 3)), 1.0)
                        for n, w in (("a", [0.9, 0.0, 0.0]), ("b", [0.0, 0.0, 0.0]))])  # fmt: skip
    zero = MethodRuns([MethodRun("zero velocity", np.zeros((3, 3)), np.zeros((3, 3)), 1.0) for _ in range(2)])
    fused.runs[0].method = fused.runs[1].method = "this project's model, estimator fused"
    table = [fused, ("this project's model, estimator frames", "unavailable: test"), zero]
    recs = [rotating, still]
    pooled = score_methods(recs, table)[0]
    alone = [score_methods(recs, table, [i])[0] for i in range(2)]
    assert pooled.angular.compared == 6 and alone[0].angular.compared == 3
    assert alone[0].angular.rmse[0] == pytest.approx(0.1) and alone[1].angular.rmse[0] == pytest.approx(0.02)
    assert pooled.angular.rmse[0] == pytest.approx(np.sqrt((0.01 + 0.0004) / 2))
    text = sequence_table({"rotating": score_methods(recs, table, [0]), "still": score_methods(recs, table, [1])})
    rows = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]] for line in text.splitlines()[2:]}
    assert rows["rotating"][2] == "0.100 / – / –"  # fused ω over zero velocity's (0/0 is no ratio)
    assert rows["rotating"][3] == "–"  # frames did not run
    assert rows["still"][2] == "–"  # 0.02 rad/s is not rotating: no ω ratio


def test_crossover_names_the_first_exposure_where_an_estimator_is_ahead():
    def point(ms: float, vo: float, fused: float, frames: float = 0.2) -> SweepPoint:
        return SweepPoint(ms * 1e-3, ms, vo, 0, {"fused": fused, "frames": frames, "blur": 0.9}, 0.01, 20)

    rising = [point(2, 0.1, 0.3), point(10, 0.5, 0.3), point(30, 1.5, 0.4)]
    assert "'fused' overtakes VO at 10 ms" in crossover(rising, "fused", "vo")
    assert "changes again" in crossover([point(2, 0.1, 0.3), point(10, 0.5, 0.3), point(30, 0.1, 0.4)], "fused", "vo")
    assert crossover([point(2, 0.1, 0.3)], "fused", "vo").startswith("VO is ahead")
    assert crossover([point(2, 0.1, 0.1, frames=0.2)], "fused", "frames").startswith("'fused' is ahead of 'frames'")
    assert crossover([point(2, 0.1, float("nan"))], "fused", "vo").startswith("no model")
    rows = [line.strip("|").split("|") for line in sweep_table(rising).splitlines()[2:]]
    assert [r[-1].strip() for r in rows] == ["VO", "frames", "frames"]  # the best of VO and the three estimators


def test_a_recorded_bag_loads_with_exact_stamps_and_its_oracle():
    rec = load_bag(DATA / "static")
    assert rec.num_frames == 12 and rec.oracle
    assert rec.exposure_time == pytest.approx(0.006)
    stamps = np.array([f.stamp_ns for f in rec.sequence.frames])
    assert stamps[0] == 1_700_000_000_000_000_000 and np.all(np.diff(stamps) > 0)
    assert rec.truth.angular is not None and len(rec.truth.angular) == 12
    oracle = score([rec], [oracle_run(rec)])
    assert oracle.failures == 0 and np.all(oracle.angular.rmse < 1e-3)  # GT flow + depth: the solver's limit


def test_vo_runs_on_a_rendered_recording_and_counts_its_pairs():
    rec = rendered_recording(800_000, "rotation", 4, 120, 160, exposure_time=0.002)
    run = vo_run(rec)
    assert run.frames == 4 and sum(run.pair_models.values()) == 3
    s = score([rec], [run])
    truth = np.sqrt(np.mean([f.sample.angular_velocity**2 for f in rec.sequence.frames], axis=0))
    assert np.all(s.angular.rmse < 0.5 * truth + 0.05)  # lightly blurred: far better than zero velocity


def test_rendered_benchmark_seeds_stay_clear_of_training():
    with pytest.raises(ValueError, match="800000"):
        rendered_recording(5, "mixed", 2, 64, 64)


def test_stage_costs_split_each_frame_into_its_stages():
    model = KnownMotionModel()
    frames = [texture(k) for k in range(4)]
    times = stage_costs(model, frames, INTRINSICS, 6, distortion=BENCH_LENS)
    assert times.frames == 6 and model.calls == 6 + 5  # after 5 warm-up frames
    parts = np.sum([times.seconds[s] for s in STAGES if s != "total"], axis=0)
    np.testing.assert_allclose(parts, times.seconds["total"], rtol=1e-9, atol=1e-9)
    assert min(times.seconds["undistort"]) > 0


def test_stage_costs_with_a_measured_depth_time_the_registration_to_the_frame_before_the_previous(monkeypatch):
    calls: list[float] = []
    original = pipeline_module.register

    def spy(*args, **kwargs):
        calls.append(args[4])  # the interval, s
        return original(*args, **kwargs)

    monkeypatch.setattr(pipeline_module, "register", spy)
    frames = [texture(k) for k in range(4)]
    depths = resized_depths([np.full((120, 160), 2.0, np.float32)] * 4, *frames[0].shape[:2])
    assert depths[0].shape == frames[0].shape[:2]
    counts = {}
    for depth in (None, depths):
        calls.clear()
        times = stage_costs(KnownMotionModel(), frames, INTRINSICS, 6, depths=depth)
        assert times.frames == 6 and min(times.seconds["registration"]) > 0
        counts[depth is not None] = np.round(np.array(calls) * 30).tolist()  # in frame intervals (30 Hz)
    assert set(counts[False]) == {1}
    assert counts[True].count(2) == len(counts[True]) - len(counts[False]) > 0


def test_the_texture_poor_pair_is_timed_with_and_without_the_dense_fallback_and_only_the_fallback_registers_it():
    costs = dense_fallback_costs(2)
    corners, dense = costs["corners only"], costs["with the dense-flow fallback"]
    assert not corners["registered"] and corners["correspondences"] < 12
    assert dense["registered"] and dense["correspondences"] >= 30
    assert all(c["p99_ms"] >= c["p50_ms"] > 0 for c in costs.values())
    table = dense_fallback_table(costs)
    assert "| with the dense-flow fallback |" in table and "no (too few)" in table


def test_quick_settings_and_bad_options():
    parser = build_parser()
    s = settings_from(parser.parse_args(["--quick", "--frames", "6"]))
    assert s.frames == 6 and s.size == (96, 128) and s.dds_memory_frames == 0
    full = settings_from(parser.parse_args(["--exposures", "2,30"]))
    assert full.exposures == (0.002, 0.030) and full.dds_memory_frames == 10_000
    with pytest.raises(ValueError, match="sequences"):
        settings_from(parser.parse_args(["--sequences", "0"]))
    with pytest.raises(SystemExit):
        parser.parse_args(["--size", "12"])


class _FarDepthModel:
    """No blur and every surface at 40 m: translation through its depth comes out far too large."""

    def __init__(self) -> None:
        from blur_imu_ros.model import ModelMetadata

        self.metadata = ModelMetadata(input_height=64, input_width=96, mean=(0.5, 0.5, 0.5), std=(0.25, 0.25, 0.25),
                                      output_stride=4)  # fmt: skip

    def run(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.zeros((2, 16, 24), np.float32), np.full((16, 24), 40.0, np.float32)


def test_the_ground_truth_depth_row_feeds_the_rendered_depth_to_the_default_estimator():
    """The benchmark's "GT depth" row: the fused solve with the rendered depth as its depth input, so a
    network depth that is wrong shows as the difference between the two rows."""
    from blur_imu_ros.bench.methods import pipeline_run

    rec = rendered_recording(800_010, "translation", 6, 120, 160, exposure_time=0.004)
    network = score([rec], [pipeline_run("network depth", rec, _FarDepthModel())])
    measured = score([rec], [pipeline_run("GT depth", rec, _FarDepthModel(), true_depth=True)])
    truth = np.sqrt(np.mean([f.sample.linear_velocity**2 for f in rec.sequence.frames], axis=0))
    assert np.linalg.norm(measured.linear.rmse) < 0.5 * np.linalg.norm(network.linear.rmse)
    assert np.linalg.norm(measured.linear.rmse) < np.linalg.norm(truth)


def test_dds_runs_alternate_the_two_estimators_and_compare_their_means(monkeypatch):
    import blur_imu_ros.bench.scripts as scripts
    from blur_imu_ros.bench.document import Report
    from blur_imu_ros.bench.sections import dds_section
    from blur_imu_ros.bench.settings import Settings

    calls = []
    hz = {"fused": iter([50.0, 54.0]), "blur": iter([60.0, 56.0])}

    def fake(model, rates, frames, threads, workers, estimator="fused"):
        calls.append((rates[0], estimator))
        out = next(hz[estimator]) if rates[0] == 120.0 else 30.0
        row = dict(rate=rates[0], sent=frames[rates[0]], estimates=10, output_hz=out, dropped=0, received_by_node=10,
                   p50_ms=1.0, p99_ms=2.0, first_quarter_p50_ms=1.0, last_quarter_p50_ms=1.0, inference_ms=9.0,
                   cpu_cores=1.0, rss_100_mib=100.0, rss_end_mib=101.0)  # fmt: skip
        return [row]

    monkeypatch.setattr(scripts, "node_over_dds", fake)
    report = Report(quick_run=True)
    dds_section(report, Settings(dds_rates=(30.0, 120.0), dds_seconds=1.0, dds_repeats=2, dds_memory_frames=0),
                None, Path("model.onnx"))  # fmt: skip
    assert calls == [(30.0, "fused"), (30.0, "blur")] * 2 + [(120.0, "fused"), (120.0, "blur")] * 2
    text = report.markdown()
    assert "120 Hz in: 50.0 / 54.0 vs 60.0 / 56.0 Hz (mean -10.3%)" in text  # 52 vs 58 Hz
    assert len(report.data["dds"]["rates"]) == len(report.data["dds"]["blur_rates"]) == 4


def test_the_heavy_blur_target_needs_fused_ahead_of_frames_and_vo_in_every_heavy_cell():
    from blur_imu_ros.bench.targets import _heavy_blur_line

    def cell(blur_px: float, fused: float, frames: float, vo: float) -> dict:
        return dict(SweepPoint(0.02, blur_px, vo, 0, {"fused": fused, "frames": frames, "blur": 1.0}, 0.0, 20).__dict__)

    points = [cell(8.0, 0.5, 0.1, 0.1), cell(24.0, 0.16, 0.17, 0.23), cell(36.0, 0.25, 0.24, 0.61)]
    line = _heavy_blur_line("violent", points)
    assert "ahead of frames in 1 / 2, of VO in 2 / 2 (every cell: **no**)" in line  # the 8 px cell not counted
    assert "(every cell: **yes**)" in _heavy_blur_line("violent", points[:2])
    assert _heavy_blur_line("violent", points[:1]) == ""
    assert _heavy_blur_line("violent", [cell(30.0, float("nan"), float("nan"), 0.6)]) == ""  # no model


def test_the_memory_target_counts_growth_from_the_settled_node():
    from blur_imu_ros.bench.targets import _memory_line

    series = {"100": 135.4, "1000": 195.4, "2000": 196.7}
    run = dict(sent=10_000, rss_100_mib=135.4, rss_end_mib=196.6, rss_series=series)
    line = _memory_line(run)
    assert "vs 195.4 MiB after 1000 (+0.6%; 135.4 MiB after 100): within 5 %: **yes**" in line
    short = dict(sent=600, rss_100_mib=100.0, rss_end_mib=110.0, rss_series={"100": 100.0})
    assert "vs 100.0 MiB after 100 (+10.0%): within 5 %: **no**" in _memory_line(short)
    assert _memory_line(dict(sent=0, rss_100_mib=float("nan"), rss_end_mib=1.0, rss_series={})) == ""


def test_stage_frames_play_back_and_forth_so_each_frame_follows_a_neighbour():
    order = [back_and_forth(k, 4) for k in range(10)]
    assert order == [0, 1, 2, 3, 2, 1, 0, 1, 2, 3]
    assert all(abs(a - b) == 1 for a, b in itertools.pairwise(order))
    assert [back_and_forth(k, 1) for k in range(3)] == [0, 0, 0]
