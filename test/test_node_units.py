"""The node's ROS-free parts: worker scheduling, parameters, input checks, diagnostics, debug images, launch file."""

from __future__ import annotations

import ast
import math
import re
import sys
import threading
import time
import types
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from node_harness import DOMAIN, INTRINSICS, OMEGA, TAU, VELOCITY, KnownMotionModel, texture, wait_until

from blur_imu_ros import inputs
from blur_imu_ros.debug_images import OutputTap, depth_image_fields, flow_to_rgb
from blur_imu_ros.diagnostics import ERROR, OK, WARN, NodeMonitor, Throttle
from blur_imu_ros.inputs import InputError, IntrinsicsSource, StampGuard, check_pixel_count
from blur_imu_ros.intrinsics import Intrinsics
from blur_imu_ros.parameters import (
    CONFIG_FIELDS,
    NODE_NAME,
    PARAMETERS,
    FallbackIntrinsics,
    defaults,
    settings_from,
)
from blur_imu_ros.pipeline import PipelineConfig, VisualImu
from blur_imu_ros.synth.render import SynthConfig
from blur_imu_ros.synth.sequence import render_sequence
from blur_imu_ros.training.validate import OracleModel
from blur_imu_ros.worker import InferenceWorker, Submission

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------ worker
class RecordingImu(VisualImu):
    """VisualImu that records which frames enter the ring buffer, from which thread."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.pushed: list[int] = []
        self.to_estimate_without_network: list[int] = []  # pushed frames marked estimate_without_network
        self.push_threads: set[int] = set()
        self.pushing = 0
        self.most_pushing_at_once = 0

    def push_frame(self, frame):
        self.pushing += 1
        self.most_pushing_at_once = max(self.most_pushing_at_once, self.pushing)
        self.pushed.append(frame.index)
        if frame.estimate_without_network:
            self.to_estimate_without_network.append(frame.index)
        self.push_threads.add(threading.get_ident())
        time.sleep(0.001)  # widen the window in which a second pushing thread would overlap
        try:
            return super().push_frame(frame)
        finally:
            self.pushing -= 1


class GatedModel(KnownMotionModel):
    """KnownMotionModel whose k-th run waits for gates[k]; counts the runs in progress at once."""

    def __init__(self, runs: int) -> None:
        super().__init__()
        self.gates = [threading.Event() for _ in range(runs)]
        self.started = [threading.Event() for _ in range(runs)]
        self._lock = threading.Lock()
        self.running = 0
        self.most_running_at_once = 0

    def run(self, image):
        with self._lock:
            k = self.calls
            self.calls += 1
            self.running += 1
            self.most_running_at_once = max(self.most_running_at_once, self.running)
        self.started[k].set()
        self.gates[k].wait(10.0)
        with self._lock:
            self.running -= 1
        return self.flow.copy(), self.depth.copy()


class Sink:
    def __init__(self) -> None:
        self.events: list[tuple[str, int]] = []
        self.received = []  # Estimates in publication order
        self.errors: list[Exception] = []
        self.ended: list[str] = []

    def estimates(self, results) -> None:
        for est, sub in results:
            assert sub.frame.index == est.frame_index
            self.events.append(("estimate", est.frame_index))
            self.received.append(est)

    def inferred(self, sub) -> None:
        self.events.append(("inferred", sub.frame.index))

    def failed(self, sub, error) -> None:
        self.events.append(("failed", sub.frame.index))
        self.errors.append(error)

    def dropped(self, sub) -> None:
        self.events.append(("dropped", sub.frame.index))

    def stream_ended(self, reason: str) -> None:
        self.ended.append(reason)

    def of(self, kind: str) -> list[int]:
        return [i for k, i in self.events if k == kind]


NO_PRIOR = dict(linear_velocity_prior=0.0, angular_velocity_prior=0.0)


class Rig:
    """A worker around a RecordingImu with a KnownMotionModel."""

    def __init__(
        self, workers: int = 1, model: KnownMotionModel | None = None, imu: type[RecordingImu] = RecordingImu, **config
    ) -> None:
        self.model = model or KnownMotionModel()
        # estimator "blur": the test textures do not move with the known motion
        config = {"estimator": "blur", **config}
        self.vimu = imu(config=PipelineConfig(exposure_time=TAU, max_frame_gap=0.3, **config), model=self.model)
        self.sink = Sink()
        self.worker = InferenceWorker(self.vimu, self.sink, workers=workers)
        self.worker.start()

    def submit(self, i: int, new_stream: str = "", wait: bool = False) -> None:
        """Submit test frame i (stamps 33 ms apart); with ``wait``, until its inference finished."""
        frame = self.vimu.prepare(texture(i), 100.0 + 0.033 * i, INTRINSICS)
        self.worker.submit(Submission(frame, "cam", new_stream))
        if wait:
            assert wait_until(lambda: i in self.sink.of("inferred"), 5)


@pytest.fixture
def rig():
    made: list[Rig] = []

    def build(
        workers: int = 1, model: KnownMotionModel | None = None, imu: type[RecordingImu] = RecordingImu, **config
    ) -> Rig:
        made.append(Rig(workers, model, imu, **config))
        return made[-1]

    yield build
    for r in made:
        r.worker.stop()


def _velocity(est) -> np.ndarray:
    return np.concatenate([est.linear_velocity, est.angular_velocity])


def _matches_known_motion(est) -> bool:
    truth = np.concatenate([VELOCITY, OMEGA])
    v = _velocity(est)
    return bool(min(np.abs(v - truth).max(), np.abs(v + truth).max()) < 1e-3)


def test_worker_infers_the_newest_frame_and_pushes_skipped_ones_in_arrival_order(rig) -> None:
    r = rig()
    r.model.gate = threading.Event()
    r.submit(0)
    assert r.model.entered.wait(5)
    for i in (1, 2, 3):  # arrive while frame 0 is inferred: 1 and 2 are superseded
        r.submit(i)
    r.model.gate.set()
    assert wait_until(lambda: r.model.calls == 2, 5)
    r.model.gate.set()
    assert wait_until(lambda: len(r.sink.received) == 2, 5)  # frame 3's after the stream went idle
    assert r.sink.of("dropped") == [1, 2]
    assert r.sink.of("inferred") == [0, 3]
    assert r.vimu.pushed == [0, 1, 2, 3]
    assert r.vimu.push_threads == {r.worker.threads[0].ident}
    assert [e.frame_index for e in r.sink.received] == [0, 3]
    assert r.vimu.stats.frames_without_motion == 2
    assert r.worker.stats.max_pick_lag == 0 and r.worker.stats.dropped == 2 and r.worker.stats.peak_backlog == 3
    assert all(_matches_known_motion(e) for e in r.sink.received)
    assert r.sink.ended and "max_frame_gap" in r.sink.ended[0]
    assert r.worker.backlog == 0


@pytest.mark.parametrize("skipped", [1, 3])
def test_skipped_frames_are_estimated_without_the_network_while_at_most_one_frame_per_thread_waits(rig, skipped):
    # frame 0 is inferred while frames 1..skipped + 1 arrive: all but the last are skipped, and pushed in one
    # batch once frame 0 settles; those with more than one frame (one thread) behind them serve as neighbours only
    r = rig()
    r.model.gate = threading.Event()
    r.submit(0)
    assert r.model.entered.wait(5)
    for i in range(1, skipped + 2):
        r.submit(i)
    r.model.gate.set()
    assert wait_until(lambda: r.model.calls == 2, 5)
    r.model.gate.set()  # the last frame's inference
    assert r.worker.wait_idle(5)
    assert r.sink.of("dropped") == list(range(1, skipped + 1))
    assert r.vimu.to_estimate_without_network == [skipped]
    assert r.worker.stats.skipped_unestimated == skipped - 1


class GatedOracle(OracleModel):
    """OracleModel (a rendered sequence's flow and depth, queued in order) whose runs wait for ``gate`` (an Event,
    cleared after each run; None: no wait)."""

    def __init__(self, height: int, width: int) -> None:
        super().__init__(height, width)
        self.gate: threading.Event | None = threading.Event()
        self.entered = threading.Event()
        self.calls = 0

    def run(self, image):
        self.calls += 1
        self.entered.set()
        if self.gate is not None:
            assert self.gate.wait(10.0)
            self.gate.clear()
        return super().run(image)


def test_a_frame_skipped_under_load_is_published_with_its_estimate_from_the_registrations() -> None:
    # fused on a rendered mixed motion: frame 1 arrives while frame 0 is inferred and is superseded by frame 2
    sequence = render_sequence(800_050, SynthConfig(height=224, width=320), 3, 30.0, "mixed", 0.008)
    model = GatedOracle(sequence.height, sequence.width)
    model.queue = [(f.sample.flow_fw, f.sample.depth) for f in (sequence.frames[0], sequence.frames[2])]
    vimu = VisualImu(config=PipelineConfig(exposure_time=sequence.exposure_time, max_frame_gap=0.3), model=model)
    sink = Sink()
    worker = InferenceWorker(vimu, sink)
    worker.start()
    try:
        frames = [vimu.prepare(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics) for f in sequence.frames]
        worker.submit(Submission(frames[0], "cam"))
        assert model.entered.wait(5)
        worker.submit(Submission(frames[1], "cam"))
        worker.submit(Submission(frames[2], "cam"))
        model.gate.set()
        assert wait_until(lambda: model.calls == 2, 5)
        model.gate.set()
        assert wait_until(lambda: sink.ended and len(sink.received) == 3, 5), sink.events
    finally:
        worker.stop()
    assert sink.of("dropped") == [1] and sink.of("estimate") == [0, 1, 2]
    skipped = sink.received[1]
    assert skipped.mode == "not_inferred" and vimu.stats.modes["not_inferred"] == 1
    # the same as VisualImu gives offline for frame 1 marked as the worker marks it, frame 2 inferred after its push
    model.gate = None
    model.queue = [(f.sample.flow_fw, f.sample.depth) for f in (sequence.frames[0], sequence.frames[2])]
    offline = VisualImu(config=vimu.config, model=model)
    frames = [offline.prepare(f.sample.image, f.stamp_ns * 1e-9, sequence.intrinsics) for f in sequence.frames]
    offline.estimate_motion(frames[0])
    frames[1].estimate_without_network = True
    estimates = offline.push_frame(frames[0]) + offline.push_frame(frames[1]) + offline.push_frame(frames[2])
    offline.estimate_motion(frames[2])
    expected = {e.frame_index: e for e in estimates + offline.finish()}[1]
    np.testing.assert_allclose(skipped.angular_velocity, expected.angular_velocity, atol=1e-9)
    np.testing.assert_allclose(skipped.linear_velocity, expected.linear_velocity, atol=1e-9)
    truth = sequence.frames[1].sample
    assert np.abs(skipped.angular_velocity - truth.angular_velocity).max() < 0.2  # measured 0.10 of 1.2 rad/s
    assert np.abs(skipped.linear_velocity - truth.linear_velocity).max() < 0.2  # measured 0.13 of 0.65 m/s


def test_three_frame_estimate_leaves_when_the_next_frame_arrives_not_after_its_inference(rig) -> None:
    r = rig()
    r.submit(0, wait=True)
    r.model.gate = threading.Event()  # frame 1's inference blocks
    r.model.entered.clear()
    r.submit(1)
    assert r.model.entered.wait(5)
    assert wait_until(lambda: r.sink.of("estimate") == [0], 5)
    assert r.model.calls == 2 and r.sink.of("inferred") == [0]  # frame 1 still being inferred
    r.model.gate.set()
    assert wait_until(lambda: r.sink.of("estimate") == [0, 1], 5)


def test_previous_only_mode_pushes_each_frame_after_its_inference(rig) -> None:
    r = rig(disambiguation="previous_only")
    for i in range(3):
        r.submit(i)
        assert wait_until(lambda i=i: r.sink.of("estimate") == list(range(i + 1)), 5)
    assert [k for k, _ in r.sink.events] == ["inferred", "estimate"] * 3
    assert r.vimu.pushed == [0, 1, 2]
    assert all(_matches_known_motion(e) for e in r.sink.received)


def test_two_workers_infer_two_frames_at_once_and_still_resolve_them_in_arrival_order(rig) -> None:
    model = GatedModel(runs=2)
    r = rig(workers=2, model=model)
    r.submit(0)
    assert model.started[0].wait(5)
    r.submit(1)  # the second thread takes it while frame 0 is still inferred
    assert model.started[1].wait(5)
    assert model.most_running_at_once == 2
    model.gates[1].set()  # frame 1 finishes first ...
    assert wait_until(lambda: r.sink.of("inferred") == [1], 5)
    assert r.sink.of("estimate") == []  # ... but frame 0's estimate needs frame 0's motion
    model.gates[0].set()
    assert wait_until(lambda: r.sink.of("estimate") == [0, 1], 5)  # frame 1's once the stream went idle
    assert r.sink.of("inferred") == [1, 0] and r.sink.of("dropped") == []
    assert r.vimu.pushed == [0, 1] and r.vimu.stats.frames_without_motion == 0
    assert all(_matches_known_motion(e) for e in r.sink.received)


@pytest.mark.parametrize("mode", ["three_frame", "previous_only"])
def test_two_workers_under_load_push_every_frame_once_in_order_one_thread_at_a_time(rig, mode) -> None:
    r = rig(workers=2, model=KnownMotionModel(delay=0.03), disambiguation=mode)
    frames = 40
    for i in range(frames):
        r.submit(i)
        time.sleep(0.004)  # frames come faster than two threads infer them: some are skipped
    assert r.worker.wait_idle(10)
    assert wait_until(lambda: r.sink.ended, 5)  # the idle stream ends, publishing its last frame
    stats = r.worker.stats
    assert r.vimu.pushed == list(range(frames))
    assert r.vimu.most_pushing_at_once == 1
    published = r.sink.of("estimate")
    assert published == sorted(set(published)) == sorted(r.sink.of("inferred"))
    assert stats.inferred == len(published) and stats.dropped == frames - stats.inferred
    assert 0 < stats.dropped < frames - 2
    assert r.vimu.stats.frames_without_motion == stats.dropped
    assert all(_matches_known_motion(e) for e in r.sink.received)


class SlowResolveImu(RecordingImu):
    """RecordingImu whose resolve of a frame with motion takes ``resolve_s`` longer (as the fused solve does
    on a slow machine)."""

    resolve_s = 0.02

    def push_frame(self, frame):
        if self._buffer and self._buffer[-1].motion is not None:  # this push resolves that frame
            time.sleep(self.resolve_s)
        return super().push_frame(frame)


def test_inference_waits_while_resolves_fall_behind_so_the_backlog_stays_bounded(rig) -> None:
    # Inference (2 ms) far faster than resolving (20 ms), frames every 4 ms: without holding inference back
    # the second thread infers frame after frame and the pushing thread's debt of resolves grows with the
    # stream (102 frames waiting after 150 were sent); held back, 17-18 on the machine this was written on.
    r = rig(workers=2, model=KnownMotionModel(delay=0.002), imu=SlowResolveImu)
    frames = 150
    for i in range(frames):
        r.submit(i)
        time.sleep(0.004)
    assert r.worker.wait_idle(20)
    assert wait_until(lambda: r.sink.ended, 5)
    assert r.worker.stats.peak_backlog <= 40, r.worker.stats
    assert r.vimu.pushed == list(range(frames))
    published = r.sink.of("estimate")
    assert published == sorted(r.sink.of("inferred")) and len(published) >= 10
    assert r.worker.stats.inferred + r.worker.stats.dropped == frames


def test_a_camera_paced_by_the_estimates_loses_no_frame_with_two_workers(rig) -> None:
    # Like a bag player that keeps two frames ahead: frame k + 2 is sent from the callback that publishes
    # frame k's estimate, i.e. while a thread is still pushing frames into the ring buffer.
    frames = 30
    r = rig(workers=2, model=KnownMotionModel(delay=0.002))
    sink_estimates = r.sink.estimates

    def estimates_then_next_frame(results) -> None:
        sink_estimates(results)
        for est, _ in results:
            if est.frame_index + 2 < frames:
                r.submit(est.frame_index + 2)

    r.sink.estimates = estimates_then_next_frame
    r.submit(0, wait=True)  # the first two frames as the camera starts: 1 once 0 is inferred
    r.submit(1)
    assert wait_until(lambda: len(r.sink.received) == frames, 10), r.sink.events
    assert r.worker.stats.dropped == 0 and r.sink.of("dropped") == []
    assert r.sink.of("estimate") == list(range(frames))


def test_worker_count_must_be_positive() -> None:
    vimu = VisualImu(config=PipelineConfig(exposure_time=TAU, estimator="blur"), model=KnownMotionModel())
    with pytest.raises(ValueError, match="workers=0: give the number of inference threads"):
        InferenceWorker(vimu, Sink(), workers=0)


def test_worker_survives_a_model_that_returns_nan(rig) -> None:
    r = rig(disambiguation="previous_only")
    r.submit(0)
    assert wait_until(lambda: r.sink.of("estimate") == [0], 5)
    r.model.nan_next = True
    r.submit(1)
    assert wait_until(lambda: r.sink.of("failed") == [1], 5)
    assert "NaN" in str(r.sink.errors[0])
    r.submit(2)
    assert wait_until(lambda: r.sink.of("estimate") == [0, 2], 5)
    assert r.vimu.pushed == [0, 1, 2] and r.worker.stats.failed == 1


def test_an_estimator_error_in_the_ring_buffer_is_a_failed_frame_and_the_worker_goes_on(rig) -> None:
    r = rig(disambiguation="previous_only")
    push_frame = r.vimu.push_frame

    def broken_once(frame):
        if frame.index == 1:
            raise TypeError("a bug in the estimator")
        return push_frame(frame)

    r.vimu.push_frame = broken_once
    for i in range(3):
        r.submit(i, wait=True)
    assert wait_until(lambda: r.sink.of("estimate") == [0, 2], 5)
    assert r.sink.of("failed") == [1] and isinstance(r.sink.errors[0], TypeError)


def test_no_result_reaches_the_sink_once_stop_is_called(rig) -> None:
    """Shutdown: a frame still in inference when stop() gives up waiting publishes nothing afterwards."""
    model = GatedModel(runs=1)
    r = rig(model=model, disambiguation="previous_only")
    r.submit(0)
    assert model.started[0].wait(5)
    r.worker.stop(timeout=0.05)  # returns while the inference thread is still in the network
    model.gates[0].set()
    r.worker.threads[0].join(5)
    assert not r.worker.threads[0].is_alive()
    assert r.sink.events == []  # neither 'inferred' nor the estimate: the node's publishers may be gone


def test_new_stream_submission_resolves_the_pending_frame_first(rig) -> None:
    r = rig()
    r.submit(0, wait=True)
    r.submit(1, wait=True)
    r.submit(2, new_stream="gap")
    assert wait_until(lambda: r.sink.of("estimate")[:2] == [0, 1], 5)
    assert r.vimu.stats.resets == 0  # the node's reset, not the pipeline's: no stamp problem reached it
    assert wait_until(lambda: r.sink.of("estimate") == [0, 1, 2], 5)
    first_of_new_stream = r.sink.received[2]
    assert math.isnan(first_of_new_stream.direction.error_backward)  # no previous neighbour


def test_apply_config_takes_effect_on_the_next_frame(rig) -> None:
    r = rig(disambiguation="previous_only", **NO_PRIOR)  # velocity = motion / tau exactly
    r.submit(0, wait=True)
    assert wait_until(lambda: len(r.sink.received) == 1, 5)
    r.worker.apply_config(replace(r.vimu.config, exposure_time=2 * TAU))
    r.submit(1)
    assert wait_until(lambda: len(r.sink.received) == 2, 5)
    first, second = r.sink.received
    np.testing.assert_allclose(np.abs(_velocity(second)), np.abs(_velocity(first)) / 2, rtol=1e-9)
    assert second.stamp == pytest.approx(100.033 + TAU, abs=1e-9)  # mid-exposure with the new tau


def test_changing_disambiguation_mode_ends_the_stream_and_resolves_the_waiting_frame(rig) -> None:
    r = rig()
    r.submit(0, wait=True)
    r.submit(1, wait=True)
    assert wait_until(lambda: r.sink.of("estimate") == [0], 5)
    r.worker.apply_config(replace(r.vimu.config, disambiguation="previous_only"))
    assert r.sink.of("estimate") == [0, 1]  # frame 1 waited for a next neighbour: resolved against frame 0
    r.submit(2)
    assert wait_until(lambda: r.sink.of("estimate") == [0, 1, 2], 5)
    r.submit(3)
    assert wait_until(lambda: r.sink.of("estimate") == [0, 1, 2, 3], 5)


# -------------------------------------------------------------- parameters
def test_params_yaml_lists_every_parameter_with_its_default() -> None:
    data = yaml.safe_load((ROOT / "config/params.yaml").read_text())
    assert list(data) == [NODE_NAME]
    assert data[NODE_NAME]["ros__parameters"] == defaults()
    settings_from(data[NODE_NAME]["ros__parameters"])


def test_every_estimator_setting_is_a_parameter_and_defaults_match_the_pipeline() -> None:
    assert set(CONFIG_FIELDS) == {f.name for f in fields(PipelineConfig)}
    assert settings_from(defaults()).config == PipelineConfig()
    assert all(spec.description for spec in PARAMETERS)
    documented = set(node_md_parameters())  # docs/node.md's table; its test below checks every column
    names = {s.name for s in PARAMETERS}
    for name in (
        "model_path",
        "providers",
        "num_threads",
        "exposure_time",
        "exposure_stamp",
        "fx",
        "fy",
        "cx",
        "cy",
        "disambiguation",
        "max_frame_gap",
        "border_crop",
        "sample_stride",
        "robust_loss",
        "frame_id",
        "output_frame_rotation",
        "image_transport",
        "qos_reliability",
        "publish_debug",
        "estimator",
        "readout_time",
    ):
        assert name in names, name
        assert name in documented, f"{name} is not in docs/node.md's parameter table"


def node_md_parameters() -> dict[str, tuple[str, str, str, str]]:
    """docs/node.md's parameter table: name -> (type, default, run time, meaning), in the table's order."""
    text = (ROOT / "docs" / "node.md").read_text(encoding="utf-8")
    section = text.split("\n## Parameters\n", 1)[1].split("\n## ", 1)[0]
    rows = re.findall(r"^\| `(\w+)` \| ([\w ]+) \| `([^`]*)` \| (yes|no) \| (.*) \|$", section, flags=re.M)
    assert len(rows) == section.count("\n| `"), "a row of docs/node.md's parameter table does not parse"
    names = [row[0] for row in rows]
    assert len(names) == len(set(names)), "a parameter is listed twice in docs/node.md"
    return {row[0]: row[1:] for row in rows}


ROS_TYPES = {bool: "bool", int: "integer", float: "double", str: "string"}


def test_docs_node_md_lists_every_parameter_with_its_type_default_and_mutability() -> None:
    """The table in docs/node.md, the node's declarations (PARAMETERS, which the node declares one by one)
    and config/params.yaml name the same parameters in the same order with the same defaults."""
    table = node_md_parameters()
    listed = yaml.safe_load((ROOT / "config/params.yaml").read_text())[NODE_NAME]["ros__parameters"]
    assert list(table) == [spec.name for spec in PARAMETERS] == list(listed)
    for spec in PARAMETERS:
        kind, default, run_time, meaning = table[spec.name]
        shown = yaml.safe_load(default)
        assert shown == spec.default == listed[spec.name], f"{spec.name}: docs/node.md says {default}"
        assert type(shown) is type(spec.default) is type(listed[spec.name]), f"{spec.name}: {default} is a {kind}"
        value = spec.default[0] if isinstance(spec.default, list) else spec.default
        expected = ROS_TYPES[type(value)] + (" array" if isinstance(spec.default, list) else "")
        assert kind == expected, f"{spec.name}: docs/node.md says {kind}, the node declares a {expected}"
        assert (run_time == "no") == spec.read_only, f"{spec.name}: docs/node.md says run time {run_time}"
        assert meaning.strip(), spec.name
        for choice in spec.choices or ():
            assert f"`{choice}`" in meaning, f"{spec.name}: docs/node.md does not list the choice {choice}"


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("exposure_time", 0.0, "exposure_time"),
        ("exposure_time", 2.0, "exposure_time"),
        ("disambiguation", "both", "disambiguation"),
        ("sample_stride", 0, "sample_stride"),
        ("border_crop", 0.5, "border_crop"),
        ("output_frame_rotation", [1.0, 2.0], "output_frame_rotation"),
        ("output_frame_rotation", [1.0, 0, 0, 0, 1, 0, 0, 0, -1], "not a rotation"),
        ("image_transport", "theora", "image_transport"),
        ("providers", [], "providers"),
        ("linear_velocity_prior", -1.0, "linear_velocity_prior"),
    ],
)
def test_settings_reject_bad_values_naming_the_parameter(name, value, message) -> None:
    values = defaults()
    values[name] = value
    with pytest.raises(ValueError, match=message):
        settings_from(values)


def test_velocity_priors_become_per_exposure_stddevs_and_zero_means_none() -> None:
    assert PipelineConfig(**NO_PRIOR).prior_stddev is None
    cfg = PipelineConfig(
        exposure_time=0.02, linear_velocity_prior=0.5, angular_velocity_prior=0.0, covariance_scale=1.0
    )
    np.testing.assert_allclose(cfg.prior_stddev, [0.01, 0.01, 0.01, np.inf, np.inf, np.inf])
    cfg = PipelineConfig(
        exposure_time=0.01, linear_velocity_prior=0.5, angular_velocity_prior=3.0, covariance_scale=1.0
    )
    np.testing.assert_allclose(cfg.prior_stddev, [0.005] * 3 + [0.03] * 3)
    cfg = PipelineConfig(
        exposure_time=0.01, linear_velocity_prior=0.0, angular_velocity_prior=3.0, covariance_scale=4.0
    )  # data worth 1/4
    np.testing.assert_allclose(cfg.prior_stddev, [np.inf] * 3 + [0.015] * 3)


def test_fallback_intrinsics_default_to_the_image_centre() -> None:
    assert FallbackIntrinsics(500.0, 400.0, -1.0, -1.0).at(640, 480) == Intrinsics(500.0, 400.0, 319.5, 239.5)
    assert FallbackIntrinsics(500.0, 400.0, 300.0, 200.0).at(640, 480) == Intrinsics(500.0, 400.0, 300.0, 200.0)
    assert not FallbackIntrinsics(0.0, 0.0, -1.0, -1.0).is_set


# ------------------------------------------------------------------ inputs
UNSET = FallbackIntrinsics(0.0, 0.0, -1.0, -1.0)
K = [100.0, 0.0, 63.5, 0.0, 100.0, 47.5, 0.0, 0.0, 1.0]


def test_intrinsics_come_from_camera_info_of_the_same_size() -> None:
    source = IntrinsicsSource("/cam/camera_info")
    with pytest.raises(InputError) as err:
        source.for_image(128, 96, UNSET)
    assert err.value.reason == inputs.NO_INTRINSICS and "has not arrived" in str(err.value)
    assert source.for_image(128, 96, FallbackIntrinsics(90.0, 90.0, -1.0, -1.0)) == Intrinsics(90, 90, 63.5, 47.5)
    assert source.update(K, 128, 96, UNSET) is None
    assert source.for_image(128, 96, FallbackIntrinsics(90.0, 90.0, -1.0, -1.0)) == Intrinsics(100, 100, 63.5, 47.5)
    with pytest.raises(InputError) as err:
        source.for_image(640, 480, UNSET)
    assert err.value.reason == inputs.CAMERA_INFO_SIZE and "640x480" in str(err.value) and "128x96" in str(err.value)


def test_uncalibrated_camera_info_falls_back_to_parameters_and_says_so_once() -> None:
    source = IntrinsicsSource("/cam/camera_info")
    fallback = FallbackIntrinsics(80.0, 80.0, 60.0, 40.0)
    notice = source.update([0.0] * 9, 128, 96, fallback)
    assert notice is not None and "uncalibrated; using the fx, fy, cx, cy parameters instead" in notice
    assert source.update([0.0] * 9, 128, 96, fallback) is None
    assert source.for_image(128, 96, fallback) == Intrinsics(80, 80, 60, 40)
    with pytest.raises(InputError, match="uncalibrated") as err:
        source.for_image(128, 96, UNSET)
    assert err.value.reason == inputs.NO_INTRINSICS


def test_uncalibrated_camera_info_without_fx_fy_says_there_is_no_output_until_one_is_set() -> None:
    notice = IntrinsicsSource("/cam/camera_info").update([0.0] * 9, 128, 96, UNSET)
    assert "using" not in notice
    assert "the fx, fy parameters are not set: no output until a calibrated camera_info arrives" in notice


@pytest.mark.parametrize(
    "k",
    [
        [math.nan, 0, 63.5, 0, 100, 47.5, 0, 0, 1],
        [100, 0, 63.5, 0, -5, 47.5, 0, 0, 1],
        [100, 0, 1e6, 0, 100, 47.5, 0, 0, 1],
        [1e-300, 0, 63.5, 0, 1e-300, 47.5, 0, 0, 1],
        [1e300, 0, 63.5, 0, 1e300, 47.5, 0, 0, 1],
    ],
)
@pytest.mark.parametrize("fallback", [UNSET, FallbackIntrinsics(80.0, 80.0, 60.0, 40.0)], ids=["no_fx", "fx_set"])
def test_camera_info_with_unusable_intrinsics_is_rejected_with_the_camera_info_remedy(k, fallback) -> None:
    source = IntrinsicsSource("/cam/camera_info")
    source.update(k, 128, 96, fallback)
    with pytest.raises(InputError) as err:
        source.for_image(128, 96, fallback)
    assert err.value.reason == inputs.BAD_INTRINSICS
    text = str(err.value)
    assert "fix the calibration that camera_info on /cam/camera_info carries" in text
    assert "; set fx" not in text and "calibrate the camera or set" not in text


def test_stamp_guard_rejects_repeats_and_small_steps_back_and_restarts_on_jumps() -> None:
    guard = StampGuard()
    assert guard.check(10.0, 0.5).new_stream == ""
    guard.accept(10.0)
    with pytest.raises(InputError) as err:
        guard.check(10.0, 0.5)
    assert err.value.reason == inputs.STAMP_REPEAT
    with pytest.raises(InputError) as err:
        guard.check(9.99, 0.5)
    assert err.value.reason == inputs.STAMP_BACK and "10.000 ms older" in str(err.value)
    assert guard.check(10.033, 0.5).new_stream == ""
    assert "exceeds max_frame_gap" in guard.check(11.0, 0.5).new_stream
    assert "jumped back" in guard.check(2.0, 0.5).new_stream
    assert guard.last == 10.0  # checks do not move it; accept does


def test_frames_closer_than_the_exposure_time_are_warned_about() -> None:
    guard = StampGuard()
    assert guard.check(10.0, 0.5).overlap_warning(0.01) == ""  # the first frame has no interval
    guard.accept(10.0)
    assert guard.check(10.033, 0.5).overlap_warning(0.01) == ""
    warning = guard.check(10.004, 0.5).overlap_warning(0.01)
    assert "4.000 ms apart are closer than exposure_time 10.000 ms" in warning and "set exposure_time" in warning
    assert guard.check(11.0, 0.5).overlap_warning(2.0) == ""  # a new stream: no interval to compare


def test_pixel_limit() -> None:
    check_pixel_count(100, 100, 10_000)
    with pytest.raises(InputError, match="max_image_pixels=9999") as err:
        check_pixel_count(100, 100, 9_999)
    assert err.value.reason == inputs.TOO_LARGE


# ------------------------------------------------------------- diagnostics
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_monitor_reports_error_without_images_warn_on_drops_and_rates() -> None:
    clock = FakeClock()
    monitor = NodeMonitor(clock)
    clock.t = 3.0
    report = monitor.report(image_timeout=2.0)
    assert report.level == ERROR and "no image received yet" in report.message
    for _ in range(30):
        monitor.image_received()
    for _ in range(20):
        monitor.estimate(latency=0.040, ambiguous=False, residual_rms=0.5)
    for _ in range(10):
        monitor.dropped_frame()
    clock.t = 4.0
    report = monitor.report(image_timeout=2.0)
    values = dict(report.values)
    assert report.level == WARN and "10 frames dropped" in report.message
    assert values["input rate (Hz)"] == "30.00" and values["output rate (Hz)"] == "20.00"
    assert values["latency p50 (ms)"] == "40.0" and values["dropped frames"] == "10"
    monitor.image_received()
    monitor.estimate(latency=0.030, ambiguous=False, residual_rms=0.5)
    clock.t = 5.0
    report = monitor.report(image_timeout=2.0)
    assert report.level == OK and report.message == "estimating at 1.0 Hz"
    monitor.rejected_frame("stamp_repeated", "image stamp repeats")
    clock.t = 8.0
    report = monitor.report(image_timeout=2.0)
    values = dict(report.values)
    assert report.level == ERROR and "no image for 4.0 s" in report.message and "1 stamp_repeated" in report.message
    assert values["rejected: stamp_repeated"] == "1" and values["last error"].startswith("stamp_repeated")
    assert values["frames received"] == "31" and values["estimates published"] == "21"


def test_throttle_holds_back_repeats_per_key_and_counts_them() -> None:
    clock = FakeClock()
    throttle = Throttle(5.0, clock)
    assert throttle.allow("a") == 0
    assert throttle.allow("a") is None
    assert throttle.allow("b") == 0
    clock.t = 2.0
    assert throttle.allow("a") is None
    clock.t = 5.5
    assert throttle.allow("a") == 2


# ------------------------------------------------------------ debug images
def test_flow_colours_encode_direction_and_magnitude() -> None:
    flow = np.zeros((2, 2, 3), np.float32)
    flow[0, 0, 0] = 4.0  # +u: hue 0 (red), full brightness
    flow[1, 0, 1] = 2.0  # +v: hue 90 deg, half brightness
    flow[:, 1, 2] = np.nan  # no flow: black
    rgb = flow_to_rgb(flow)
    assert rgb.shape == (2, 3, 3) and rgb.dtype == np.uint8
    assert tuple(rgb[0, 0]) == (255, 0, 0)
    r, g, b = (int(c) for c in rgb[0, 1])
    assert g > r and g > b and 120 <= g <= 135  # yellow-green hue at half brightness
    assert tuple(rgb[1, 2]) == (0, 0, 0)
    assert tuple(rgb[1, 0]) == (0, 0, 0)  # zero flow


def test_depth_image_is_32fc1_metres_and_tap_keeps_the_last_outputs() -> None:
    model = KnownMotionModel()
    tap = OutputTap(model)
    assert tap.last() is None and tap.metadata is model.metadata
    flow, depth = tap.run(np.zeros((1, 3, 48, 64), np.float32))
    fields_ = depth_image_fields(depth)
    assert fields_["encoding"] == "32FC1" and fields_["step"] == 4 * depth.shape[1]
    np.testing.assert_array_equal(np.frombuffer(fields_["data"], "<f4").reshape(depth.shape), depth)
    assert tap.last()[0] is flow


# ------------------------------------------------------------- launch file
def test_launch_file_starts_the_node_with_params_file_and_remappings(monkeypatch) -> None:
    source = (ROOT / "launch/visual_imu.launch.py").read_text()
    ast.parse(source)
    created = {}

    def record(kind):
        def make(*args, **kwargs):
            created.setdefault(kind, []).append((args, kwargs))
            return (kind, args, kwargs)

        return make

    stubs = {
        "launch": types.SimpleNamespace(LaunchDescription=record("LaunchDescription")),
        "launch.actions": types.SimpleNamespace(DeclareLaunchArgument=record("DeclareLaunchArgument")),
        "launch.substitutions": types.SimpleNamespace(LaunchConfiguration=lambda name: f"$({name})"),
        "launch_ros.actions": types.SimpleNamespace(Node=record("Node")),
        "ament_index_python.packages": types.SimpleNamespace(get_package_share_directory=lambda p: f"/share/{p}"),
    }
    for name, module in stubs.items():
        monkeypatch.setitem(sys.modules, name, module)
    namespace: dict = {}
    exec(compile(source, "visual_imu.launch.py", "exec"), namespace)
    namespace["generate_launch_description"]()
    ((_, node),) = created["Node"]
    assert node["package"] == "blur_imu_ros" and node["executable"] == "node" and node["name"] == NODE_NAME
    assert node["parameters"][0] == "$(params_file)"
    assert node["parameters"][1] == {"use_sim_time": "$(use_sim_time)"}
    remapped = dict(node["remappings"])
    assert set(remapped) == {
        "image",
        "image/compressed",
        "camera_info",
        "imu/data_raw",
        "twist",
        "twist_with_covariance",
    }
    args = {a[0]: kw["default_value"] for a, kw in created["DeclareLaunchArgument"]}
    assert args["params_file"] == "/share/blur_imu_ros/config/params.yaml"
    assert args["image"] == "/camera/image_raw" and args["camera_info"] == "/camera/camera_info"


def test_node_restores_the_core_logger_when_destroyed() -> None:
    import logging

    import rclpy

    from blur_imu_ros.ros.node import BlurImuNode

    core = logging.getLogger("blur_imu_ros")
    before = (core.level, core.propagate, list(core.handlers))
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    try:
        node = BlurImuNode(model=KnownMotionModel(), context=context)
        assert core.propagate is False and len(core.handlers) == len(before[2]) + 1  # bridged to the ROS logger
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
    assert (core.level, core.propagate, list(core.handlers)) == before


@pytest.mark.parametrize(
    ("asked", "events_missing", "kind"),
    [("events", False, "events"), ("events", True, "single_threaded"), ("single_threaded", False, "single_threaded")],
)
def test_the_executor_parameter_picks_the_executor_and_warns_where_rclpy_lacks_events(
    asked, events_missing, kind, monkeypatch, capfd
) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from blur_imu_ros.ros.node import BlurImuNode, create_executor

    if events_missing:  # an rclpy without rclpy.experimental: its import raises ImportError
        monkeypatch.setitem(sys.modules, "rclpy.experimental", None)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN)
    node = BlurImuNode(
        model=KnownMotionModel(), context=context, parameter_overrides=[Parameter("executor", value=asked)]
    )
    executor = create_executor(node)
    try:
        assert node.spun_by.startswith(f"{kind} (")
        assert isinstance(executor, SingleThreadedExecutor) == (kind == "single_threaded")
        assert node in executor.get_nodes()
        executor.spin_once(timeout_sec=0.01)
        warned = "has no rclpy.experimental.EventsExecutor" in capfd.readouterr().err
        assert warned == events_missing
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.shutdown(context=context)
