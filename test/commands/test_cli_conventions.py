"""What a Unix shell user expects of `uav-harvest`: a closed pipe (`| head`) ends a command quietly, and the
help text reads clean (one "(default: ...)" per option, no printf escapes such as a literal "%%")."""
from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from uav_harvest.cli import build_parser

REPO = Path(__file__).resolve().parents[2]
SAMPLE_BAG = next((REPO / "bags" / "sample").iterdir())


def every_parser(parser: argparse.ArgumentParser, path: tuple[str, ...] = ("uav-harvest",)):
    """The parser and every sub-command's parser below it, with the words that reach it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, subparser in action.choices.items():
                yield from every_parser(subparser, (*path, name))


COMMANDS = [words[1:] for words, _ in every_parser(build_parser())]


def run_into_a_closed_pipe(arguments: list[str]) -> subprocess.CompletedProcess:
    """Run the CLI with its stdout a pipe whose reader has already gone (as `| head` after its lines)."""
    process = subprocess.Popen([sys.executable, "-m", "uav_harvest.cli", *arguments], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()  # the reader is gone before the command writes its first line
    stderr = process.stderr.read().decode()
    return subprocess.CompletedProcess(arguments, process.wait(timeout=300), "", stderr)


@pytest.mark.parametrize("arguments", [[*words, "--help"] for words in COMMANDS] + [["bag", "info", str(SAMPLE_BAG)]],
                         ids=lambda arguments: " ".join(arguments[:3]))
def test_a_closed_pipe_ends_the_command_quietly(arguments):
    result = run_into_a_closed_pipe(arguments)
    assert "Traceback" not in result.stderr and "BrokenPipeError" not in result.stderr, result.stderr
    assert result.returncode == 0, result.stderr


def test_bag_info_into_head_prints_its_first_lines_and_no_traceback():
    result = subprocess.run(f"'{sys.executable}' -m uav_harvest.cli bag info '{SAMPLE_BAG}' | head -n 2", shell=True,
                            cwd=REPO, capture_output=True, text=True, timeout=300)
    assert len(result.stdout.splitlines()) == 2 and result.stderr == "", result.stderr


def help_entries(parser: argparse.ArgumentParser) -> list[tuple[str, str]]:
    """(option, its help as printed) for every argument of the parser."""
    formatter = parser._get_formatter()
    entries = []
    for action in parser._actions:
        if action.help is argparse.SUPPRESS or action.help is None:
            continue
        entries.append((", ".join(action.option_strings) or action.dest, formatter._expand_help(action)))
    return entries


@pytest.mark.parametrize("words", COMMANDS, ids=lambda words: " ".join(words) or "uav-harvest")
def test_help_text_is_clean(words):
    parser = dict(every_parser(build_parser()))[("uav-harvest", *words)]
    text = parser.format_help()
    assert "%%" not in text and "%(" not in text, "a printf escape is printed literally"
    for option, help_text in help_entries(parser):
        assert len(re.findall(r"\(default:", help_text)) <= 1, f"{option}: {help_text}"
        assert "(default: None)" not in help_text, f"{option}: {help_text}"


def evaluate_stderr(cache: Path, seed: int, *extra: str, terminal: bool = False) -> str:
    """What `uav-harvest evaluate` (a Monte Carlo run with a progress bar) writes on stderr: a pipe, or a
    pseudo-terminal with ``terminal``. Each call flies other seeds: a cached evaluation draws no bar."""
    import fcntl
    import os
    import pty
    import struct
    import termios

    command = [sys.executable, "-m", "uav_harvest.cli", "evaluate", "--map", "manhattan32", "--policy", "greedy",
               "--episodes", "3", "--seed", str(seed), "--set", "flight_time=20", *extra]
    env = {**os.environ, "UAV_HARVEST_CACHE": str(cache)}
    env.pop("UAV_HARVEST_PROGRESS", None)
    if not terminal:
        return subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=300).stderr
    leader, follower = pty.openpty()
    # A terminal of 24 rows x 100 columns (a new pseudo-terminal has 0 columns, where tqdm draws nothing).
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))
    process = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    written = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        written += chunk
    process.wait(timeout=300)
    os.close(leader)
    return written.decode(errors="replace")


def test_progress_bars_only_on_a_terminal_or_with_progress(tmp_path):
    bar = re.compile(r"\d/3 \[")  # tqdm's "n/total [elapsed<left, rate]"
    assert not bar.search(evaluate_stderr(tmp_path, 1)), "a bar was drawn into a pipe"
    assert bar.search(evaluate_stderr(tmp_path, 2, "--progress"))
    assert bar.search(evaluate_stderr(tmp_path, 3, terminal=True))
    assert not bar.search(evaluate_stderr(tmp_path, 4, "--quiet", terminal=True))
