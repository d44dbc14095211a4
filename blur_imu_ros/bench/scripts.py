"""The benchmark scripts of a source checkout (bench/*.py): imported for their functions, or run for their output.

They are not installed with the package, so ``blur-imu-bench`` uses them only when it runs from a source
tree (SOURCE_ROOT/bench exists); sections that need them say so otherwise.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

from .tables import markdown_table, number


def find_source_root() -> Path:
    """The source checkout: the folder above this package when it holds bench/ (running from source), else
    the current directory when it does (an installed package run from the checkout), else the former."""
    here = Path(__file__).resolve().parents[2]
    for candidate in (here, Path.cwd()):
        if (candidate / "bench" / "bench_node.py").is_file():
            return candidate
    return here


SOURCE_ROOT = find_source_root()  # holds bench/ and test/data/ in a source checkout
BENCH_DIR = SOURCE_ROOT / "bench"


class ScriptMissing(RuntimeError):
    """A bench script of the source checkout is not there (an installed package has none)."""


def script_path(name: str) -> Path:
    path = BENCH_DIR / name
    if not path.is_file():
        raise ScriptMissing(f"{path} not found: run blur-imu-bench from a source checkout for this section")
    return path


def load_script(name: str) -> ModuleType:
    """Import bench/<name> as a module (its main() is not run)."""
    path = script_path(name)
    spec = importlib.util.spec_from_file_location(f"blur_imu_bench_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ImportError(f"{path} cannot be imported as a Python module")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_script(name: str, args: list[str]) -> tuple[int, str]:
    """Run bench/<name> with this Python and the source tree on PYTHONPATH; (exit code, stdout [+ error])."""
    path = script_path(name)
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(SOURCE_ROOT), os.environ.get("PYTHONPATH")) if p),
    }
    done = subprocess.run(
        [sys.executable, str(path), *args], capture_output=True, text=True, env=env, cwd=SOURCE_ROOT, check=False
    )
    text = done.stdout.strip() or "(no output)"
    if done.returncode:
        last = done.stderr.strip().splitlines()[-1:] or ["no error output"]
        text += f"\n(exit code {done.returncode}: {last[0]})"
    return done.returncode, text


def node_over_dds(
    model: Path,
    rates: tuple[float, ...],
    frames: dict[float, int],
    threads: int,
    workers: int,
    disambiguation: str = "three_frame",
    qos: str = "reliable",
    estimator: str = "fused",
) -> list[dict]:
    """bench/bench_node.py's measurement (a fresh node and publisher process per run) at each rate.

    frames: frames to send per rate; threads, workers: the node's num_threads and inference_workers; estimator: the
    node's estimator.
    Returns its result dicts (rate, sent, estimates, output_hz, p50_ms,
    p99_ms, first/last_quarter_p50_ms, cpu_cores, rss_100_mib, rss_end_mib, dropped, received_by_node ...).
    """
    bench_node = load_script("bench_node.py")
    results = []
    with tempfile.TemporaryDirectory(prefix="blur_imu_bench_ros_log_") as log_dir:
        for rate in rates:
            args = argparse.Namespace(
                model=str(model),
                frames=int(frames[rate]),
                disambiguation=disambiguation,
                num_threads=threads,
                workers=workers,
                qos=qos,
                estimator=estimator,
            )
            try:
                results.append(bench_node.run_rate(args, rate, log_dir))
            except SystemExit as exc:  # bench_node reports a node that did not start this way
                raise RuntimeError(f"bench/bench_node.py at {rate:g} Hz: {exc}") from None
    return results


def node_table(results: list[dict]) -> str:
    """The DDS figures per run (latencies ms, CPU in cores, RSS MiB)."""
    rows = []
    for r in results:
        sent = r["sent"]
        growth = r["rss_end_mib"] / r["rss_100_mib"] - 1 if r["rss_100_mib"] == r["rss_100_mib"] else float("nan")
        rows.append(
            [
                f"{r['rate']:g}",
                str(sent),
                number(r["output_hz"]),
                f"{1 - r['estimates'] / sent:.1%}",
                f"{number(r['dropped'], 0)}/{number(r['received_by_node'], 0)}",
                number(r["p50_ms"]),
                number(r["p99_ms"]),
                f"{number(r['first_quarter_p50_ms'])} → {number(r['last_quarter_p50_ms'])}",
                number(r["inference_ms"]),
                number(r["cpu_cores"], 2),
                number(r["rss_100_mib"]),
                number(r["rss_end_mib"]),
                "–" if growth != growth else f"{growth:+.1%}",
            ]
        )
    return markdown_table(
        [
            "input (Hz)",
            "frames sent",
            "estimates (Hz)",
            "frames without estimate",
            "node dropped/received",
            "latency p50 (ms)",
            "latency p99 (ms)",
            "p50 first → last quarter (ms)",
            "inference (ms)",
            "node CPU (cores)",
            "RSS after 100 (MiB)",
            "RSS at end (MiB)",
            "RSS growth",
        ],
        rows,
    )
