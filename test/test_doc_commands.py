"""Every command line shown in the README and docs/ still parses.

The shell blocks (```sh, ```bash, ...) of README.md and docs/*.md are split into commands. A console tool
of setup.py (`blur-imu-*`, or `python -m blur_imu_ros.X`) runs its `--help` through its own main, in
process; every option of the documented line must be in that help, and the documented arguments must
parse with the tool's own parser (a missing required argument is allowed: documents show parts of
lines). `make X` needs a target X in the Makefile; `ros2 run blur_imu_ros EXE` an executable that
setup.py installs; `ros2 launch blur_imu_ros FILE` a launch file that declares each `name:=` argument;
`-p NAME:=`, `ros2 param set NODE NAME` a parameter of the node.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import re
import shlex
from collections.abc import Callable
from functools import cache
from pathlib import Path

import pytest

from blur_imu_ros.parameters import SPECS

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^[ \t]*```(?:sh|bash|shell|console|zsh)[ \t]*\n(.*?)^[ \t]*```", re.M | re.S)
SEPARATORS = {"&&", "||", ";", "|"}
ROS_PARAMETERS = {"use_sim_time"}  # parameters every ROS 2 node has
PACKAGE = "blur_imu_ros"


class _Captured(Exception):
    def __init__(self, parser: argparse.ArgumentParser) -> None:
        self.parser = parser


# ------------------------------------------------------------------ what the repository provides
@cache
def console_scripts() -> dict[str, str]:
    """setup.py's console_scripts: tool name -> module."""
    text = (ROOT / "setup.py").read_text()
    return dict(re.findall(r'"(blur-imu-[\w-]+) = ([\w.]+):main"', text))


@cache
def lib_executables() -> set[str]:
    """What setup.py installs into lib/blur_imu_ros (what `ros2 run blur_imu_ros EXE` runs)."""
    text = (ROOT / "setup.py").read_text()
    listed = re.search(r'\(f"lib/\{PACKAGE\}", \[([^\]]*)\]\)', text)
    assert listed, "setup.py installs no lib/blur_imu_ros executables"
    return {Path(p).name for p in re.findall(r'"([^"]+)"', listed.group(1))}


@cache
def make_targets() -> set[str]:
    return set(re.findall(r"^([\w./-]+)\s*:(?!=)", (ROOT / "Makefile").read_text(), flags=re.M))


# ------------------------------------------------------------------ the documents' commands
def shell_lines(text: str) -> list[str]:
    """The lines of the shell blocks, continuation lines joined."""
    lines: list[str] = []
    for block in FENCE.findall(text):
        pending = ""
        for raw in block.splitlines():
            if raw.rstrip().endswith("\\"):
                pending += raw.rstrip()[:-1] + " "
                continue
            line = (pending + raw).strip()
            pending = ""
            if line:
                lines.append(line)
    return lines


def commands(line: str) -> list[list[str]]:
    """The commands of one shell line, without comments, environment assignments, nice and sudo."""
    line = re.sub(r"\$\([^()]*\)", "SUBSTITUTED", line)
    lexer = shlex.shlex(line, posix=True, punctuation_chars=";&|")
    lexer.whitespace_split = True
    lexer.commenters = "#"
    result: list[list[str]] = []
    current: list[str] = []
    for token in [*lexer, ";"]:
        if token in SEPARATORS:
            while current and (re.match(r"^[A-Za-z_]\w*=", current[0]) or current[0] in ("nice", "sudo")):
                current = current[3:] if current[:2] == ["nice", "-n"] else current[1:]
            if current:
                result.append(current)
            current = []
        else:
            current.append(token)
    return result


def documented_commands() -> list[tuple[str, str]]:
    """(where, line) of every command line in the README and docs/."""
    found = []
    for path in DOCUMENTS:
        for line in shell_lines(path.read_text(encoding="utf-8")):
            found.append((f"{path.relative_to(ROOT)}: {line}", line))
    return found


# ------------------------------------------------------------------ checks
def _tool_main(tokens: list[str]) -> tuple[str, Callable[..., int], list[str]] | None:
    """(name, main, arguments) when the command runs one of the package's console tools."""
    name = Path(tokens[0]).name
    if name in console_scripts():
        module = console_scripts()[name]
        return name, importlib.import_module(module).main, tokens[1:]
    if re.fullmatch(r"python3?", name) and len(tokens) > 2 and tokens[1] == "-m" and tokens[2].startswith(PACKAGE):
        return tokens[2], importlib.import_module(tokens[2]).main, tokens[3:]
    return None


def _capture_parser(main: Callable[..., int], argv: list[str]) -> argparse.ArgumentParser:
    """The parser that ``main`` builds (its parse_args call is stopped before anything runs)."""
    original = argparse.ArgumentParser.parse_args

    def capture(self, *args, **kwargs):
        raise _Captured(self)

    argparse.ArgumentParser.parse_args = capture
    try:
        main(argv)
    except _Captured as captured:
        return captured.parser
    finally:
        argparse.ArgumentParser.parse_args = original
    raise AssertionError("main() did not parse its arguments")


def _subcommand(parser: argparse.ArgumentParser, args: list[str]) -> list[str]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) and args and args[0] in action.choices:
            return [args[0]]
    return []


@cache
def _help(name: str, main: Callable[..., int], sub: tuple[str, ...]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as exited:
        main([*sub, "--help"])
    assert exited.value.code in (0, None), f"{name} {' '.join(sub)} --help exited with {exited.value.code}"
    return out.getvalue()


def _tool_problems(name: str, main: Callable[..., int], args: list[str]) -> list[str]:
    if name == "blur-imu-node":
        return _ros_args_problems(args)
    parser = _capture_parser(main, ["--help"])
    sub = _subcommand(parser, args)
    helptext = _help(name, main, tuple(sub))
    known = set(re.findall(r"(?<![\w-])(--?[A-Za-z][\w-]*)", helptext))
    problems = [
        f"{name}: option {option} is not in its --help"
        for option in (a.split("=", 1)[0] for a in args if a.startswith("-") and not _is_number(a))
        if option not in known
    ]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            parser.parse_args(args)
        except SystemExit as exc:
            message = err.getvalue().strip().splitlines()[-1] if err.getvalue().strip() else str(exc)
            if "the following arguments are required" not in message:
                problems.append(f"{name}: {message}")
    return problems


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _ros_args_problems(args: list[str]) -> list[str]:
    problems = []
    for i, token in enumerate(args):
        if token == "-p" and i + 1 < len(args):
            name = args[i + 1].split(":=", 1)[0]
            if name not in SPECS and name not in ROS_PARAMETERS:
                problems.append(f"-p {name}: not a parameter of the node")
        if token == "--params-file" and i + 1 < len(args):
            path = args[i + 1]
            if not path.startswith(("/", "SUBSTITUTED", "$")) and not (ROOT / path).is_file():
                problems.append(f"--params-file {path}: no such file in the repository")
    return problems


def problems_of(line: str) -> list[str]:
    """What no longer holds of one documented command line (empty: it parses)."""
    problems: list[str] = []
    for tokens in commands(line):
        tool = _tool_main(tokens)
        if tool is not None:
            problems += _tool_problems(*tool)
        elif re.fullmatch(r"(.*/)?python3?", tokens[0]) and len(tokens) > 1 and tokens[1].endswith(".py"):
            if not (ROOT / tokens[1]).is_file():
                problems.append(f"{tokens[1]}: no such script in the repository")
        elif tokens[0] == "make":
            targets = [t for t in tokens[1:] if not t.startswith("-") and "=" not in t]
            problems += [f"make {t}: no such target in the Makefile" for t in targets if t not in make_targets()]
        elif tokens[:3] == ["ros2", "run", PACKAGE]:
            exe = tokens[3] if len(tokens) > 3 else ""
            if exe not in lib_executables():
                problems.append(f"ros2 run {PACKAGE} {exe}: setup.py installs no such executable")
            elif exe == "replay":
                problems += _tool_problems(
                    "blur-imu-replay", importlib.import_module(f"{PACKAGE}.replay").main, tokens[4:]
                )
            else:
                problems += _ros_args_problems(tokens[4:])
        elif tokens[:3] == ["ros2", "launch", PACKAGE]:
            launch = ROOT / "launch" / (tokens[3] if len(tokens) > 3 else "")
            if not launch.is_file():
                problems.append(f"ros2 launch {PACKAGE}: no launch file {launch.name}")
                continue
            declared = launch.read_text()
            for arg in tokens[4:]:
                name = arg.split(":=", 1)[0]
                if ":=" in arg and f'"{name}"' not in declared:
                    problems.append(f"{launch.name}: no launch argument {name}")
        elif tokens[:3] == ["ros2", "param", "set"] and len(tokens) > 4 and tokens[4] not in SPECS:
            problems.append(f"ros2 param set: {tokens[4]} is not a parameter of the node")
    return problems


DOCUMENTED = documented_commands()


@pytest.mark.parametrize("line", [line for _, line in DOCUMENTED], ids=[where for where, _ in DOCUMENTED])
def test_documented_command_parses(line: str) -> None:
    assert problems_of(line) == []


def test_the_documents_show_the_commands_this_test_checks() -> None:
    """The extraction finds the tools, make targets and ros2 commands (a broken extractor passes nothing)."""
    tools = {tokens[0] for _, line in DOCUMENTED for tokens in commands(line)}
    firsts = {" ".join(tokens[:2]) for _, line in DOCUMENTED for tokens in commands(line)}
    assert {
        "blur-imu-replay",
        "blur-imu-bench",
        "blur-imu-synth",
        "blur-imu-train",
        "blur-imu-validate",
        "blur-imu-export-official",
    } <= tools
    assert {"make demo", "make test", "ros2 run", "ros2 launch"} <= firsts
    assert commands("ROS_DOMAIN_ID=92 nice -n 10 blur-imu-bench --quick  # smoke") == [["blur-imu-bench", "--quick"]]
    assert commands("cd ws && make x; ls | wc") == [["cd", "ws"], ["make", "x"], ["ls"], ["wc"]]


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("blur-imu-replay bag --image-topic /cam --removed-option 3", "--removed-option is not in its --help"),
        ("blur-imu-replay bag --image-topic /cam --estimator sideways", "invalid choice"),
        ("blur-imu-synth samples --out d --count 3 --no-such-flag", "--no-such-flag"),
        ("nice -n 10 blur-imu-bench --sections accuracy --frobnicate", "--frobnicate"),
        ("python -m blur_imu_ros.demo --bag samples/demo --speed 2", "--speed"),
        ("make demo no-such-target", "make no-such-target: no such target"),
        ("ros2 run blur_imu_ros no_such_exe", "no such executable"),
        ("ros2 run blur_imu_ros node --ros-args -p exposure_tme:=0.01", "-p exposure_tme"),
        ("ros2 run blur_imu_ros replay bag --image-topic /cam --gt-imu /imu", "--gt-imu is not in its --help"),
        ("ros2 launch blur_imu_ros visual_imu.launch.py camera:=/c", "no launch argument camera"),
        ("ros2 param set /blur_imu_node exposure 0.01", "exposure is not a parameter"),
        ("python bench/bench_nothing.py --rates 60", "bench/bench_nothing.py: no such script"),
        ("blur-imu-export-official --checkpoint c.pth --output o.onnx --opset 17", "--opset"),
    ],
)
def test_a_removed_option_or_target_is_reported(line: str, expected: str) -> None:
    problems = problems_of(line)
    assert any(expected in p for p in problems), problems
