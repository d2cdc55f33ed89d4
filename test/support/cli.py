"""``uav-harvest ARGV`` run in the test's own process, and the one-line error every bad input must give."""
from __future__ import annotations

from uav_harvest.cli import main


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Exit code, stdout and stderr of ``uav-harvest ARGV``; argparse's usage errors exit 2 like the rest."""
    try:
        code = main(list(argv))
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 2
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def error_lines(err: str) -> list[str]:
    """The lines of stderr that are not blank."""
    return [line for line in err.splitlines() if line.strip()]


def assert_one_line_error(code: int, err: str, *fragments: str) -> None:
    """Exit code 2 and one stderr line, ``uav-harvest: error: ...`` naming every fragment; no traceback."""
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uav-harvest: error: "), err
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
