"""The machine a benchmark ran on (CPU model, cores, load, versions): the header of every results file."""

from __future__ import annotations

import os
import platform
import subprocess
import time
from dataclasses import asdict, dataclass
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (Linux), else platform.processor()."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(module: str) -> str:
    try:
        return str(__import__(module).__version__)
    except Exception:  # not installed, or a broken install: the header says so instead of failing
        return "not installed"


def _git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
            timeout=10,
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass(frozen=True)
class Machine:
    """What the figures were measured on."""

    date: str  # local time, ISO 8601
    cpu: str
    cores: int  # logical CPUs this process may run on
    load_average: float  # 1-minute load when the benchmark started
    system: str
    python: str
    onnxruntime: str
    opencv: str
    numpy: str
    commit: str

    def markdown(self) -> str:
        return (
            f"- date: {self.date}\n- CPU: {self.cpu}, {self.cores} cores (load average {self.load_average:.2f} "
            f"at start)\n- {self.system}, Python {self.python}, onnxruntime {self.onnxruntime}, OpenCV "
            f"{self.opencv}, numpy {self.numpy}\n- commit: {self.commit}"
        )

    def to_dict(self) -> dict:
        return asdict(self)


def this_machine() -> Machine:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return Machine(
        date=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        cpu=cpu_model(),
        cores=cores,
        load_average=os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan"),
        system=f"{platform.system()} {platform.release()}",
        python=platform.python_version(),
        onnxruntime=_version("onnxruntime"),
        opencv=_version("cv2"),
        numpy=_version("numpy"),
        commit=_git_commit(),
    )
