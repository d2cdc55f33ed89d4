"""Start node executables as child processes, wait for their log lines, stop them without orphans.

Used by the tests and by ``uav-harvest mission``. Each :class:`NodeProcess` runs
``<prefix>/lib/uav_harvest/<executable>`` (where ``ros2 run`` looks) with ``--ros-args ...``; a reader
thread collects its merged stdout/stderr so the pipe never fills and :meth:`NodeProcess.wait_for`
can wait for a line with a timeout. Stopping sends SIGTERM (the nodes shut down cleanly on it),
waits, then SIGKILLs. On Linux the child also gets SIGTERM from the kernel if the process that started
it dies (``PR_SET_PDEATHSIG``), and an ``atexit`` hook stops whatever is still running, so no node
outlives its launcher.
"""
from __future__ import annotations

import atexit
import ctypes
import os
import re
import signal
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import yaml

from uav_harvest.errors import UserInputError

PACKAGE = "uav_harvest"
_LIVE: weakref.WeakSet[NodeProcess] = weakref.WeakSet()


def node_executable(name: str, prefix: str | Path | None = None) -> Path:
    """``<prefix>/lib/uav_harvest/<name>``. Without ``prefix``: this interpreter's (the venv of `make setup`),
    else the package's prefix in the ament index, as ``ros2 run`` finds it (a colcon workspace's install/ on
    a ROS 2 system, where the interpreter's venv holds only the Python dependencies)."""
    path = Path(prefix or sys.prefix) / "lib" / PACKAGE / name
    if path.exists() or prefix is not None:
        if not path.exists():
            raise UserInputError(f"node executable not found: {path} (run `make setup`)")
        return path
    try:
        from ament_index_python.packages import get_package_prefix  # deferred: ament_index_python

        indexed = Path(get_package_prefix(PACKAGE)) / "lib" / PACKAGE / name
    except Exception:  # ament_index_python absent, or the package not in AMENT_PREFIX_PATH
        indexed = None
    if indexed is not None and indexed.exists():
        return indexed
    raise UserInputError(f"node executable not found: {path} (run `make setup`, or source the colcon "
                         "workspace's install/setup.bash)")


def ros_arguments(
    *,
    params_file: str | Path | None = None,
    parameters: Mapping[str, bool | int | float | str] | None = None,
    namespace: str | None = None,
    node_name: str | None = None,
    log_level: str | None = None,
) -> list[str]:
    """``--ros-args`` with a params file, ``-p name:=value`` overrides (after it: they win) and remaps."""
    args = ["--ros-args"]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    for name, value in (parameters or {}).items():
        args += ["-p", f"{name}:={_param_text(value)}"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    if node_name:
        args += ["-r", f"__node:={node_name}"]
    if log_level:
        args += ["--log-level", log_level]
    return args


def _param_text(value: bool | int | float | str) -> str:
    """A ``-p`` value that rcl parses back to the same type (YAML)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        text = repr(value)
        if "e" in text and "." not in text:
            text = text.replace("e", ".0e")  # YAML 1.1 floats need the dot: 1.0e-07
        return text if any(c in text for c in ".n") else f"{text}.0"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    # Quote strings YAML would read as something else (numbers, booleans, empty).
    if text == "" or re.fullmatch(r"[-+.\w]*", text) is None or _yaml_is_not_string(text):
        return "'" + text.replace("'", "''") + "'"
    return text


def _yaml_is_not_string(text: str) -> bool:
    try:
        return not isinstance(yaml.safe_load(text), str)
    except yaml.YAMLError:
        return True


def _catches(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler for ``signum`` (Linux: the SigCgt mask of /proc/<pid>/status);
    a signal it does not catch would kill it instead."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    except (OSError, ValueError):
        pass
    return False


def _load_prctl():
    """libc's prctl, loaded in the parent: the pre-exec hook must not import or allocate much."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None


_PRCTL = _load_prctl()
_PR_SET_PDEATHSIG = 1


def _die_with_parent() -> None:
    """preexec_fn: the kernel SIGTERMs this child when the thread that started it dies (Linux).

    Start nodes from a thread that lives as long as they should (the main thread).
    """
    _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGTERM))


class NodeProcess:
    """One running node executable (see the module docstring)."""

    def __init__(self, executable: str | Path, args: Sequence[str] = (), *, name: str | None = None,
                 env: Mapping[str, str] | None = None, cwd: str | Path | None = None,
                 echo: bool = False) -> None:
        self.executable = Path(executable) if os.sep in str(executable) else node_executable(str(executable))
        self.args = [str(a) for a in args]
        self.name = name or self.executable.name
        self.echo = echo
        self._lines: list[str] = []
        self._condition = threading.Condition()
        environment = dict(os.environ if env is None else env)
        environment.setdefault("PYTHONUNBUFFERED", "1")
        # One line per log record, no colour codes: easier to match and to read in a file.
        environment.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        environment.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")
        self.process = subprocess.Popen(
            [str(self.executable), *self.args], stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True, bufsize=1, env=environment, cwd=cwd,
            preexec_fn=_die_with_parent if _PRCTL is not None else None,
        )
        self._reader = threading.Thread(target=self._read, name=f"{self.name}-output", daemon=True)
        self._reader.start()
        _LIVE.add(self)

    @property
    def pid(self) -> int:
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return self.process.poll()

    def running(self) -> bool:
        return self.process.poll() is None

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            line = line.rstrip("\n")
            if self.echo:
                print(f"[{self.name}] {line}", file=sys.stderr, flush=True)
            with self._condition:
                self._lines.append(line)
                self._condition.notify_all()
        with self._condition:
            self._condition.notify_all()

    def output(self) -> str:
        """Everything the process printed so far."""
        with self._condition:
            return "\n".join(self._lines)

    def lines(self) -> list[str]:
        with self._condition:
            return list(self._lines)

    def wait_for(self, pattern: str | re.Pattern, timeout: float, start: int = 0) -> str:
        """The first output line (from line index ``start``) matching the regex ``pattern``.

        Raises TimeoutError (with the output so far) if none appears within ``timeout`` seconds, or
        RuntimeError if the process exits first.
        """
        regex = re.compile(pattern) if isinstance(pattern, str) else pattern
        deadline = time.monotonic() + timeout
        index = start
        with self._condition:
            while True:
                for line in self._lines[index:]:
                    if regex.search(line):
                        return line
                index = len(self._lines)
                if not self._reader.is_alive():
                    raise RuntimeError(f"{self.name} exited (code {self.process.poll()}) before printing "
                                       f"/{regex.pattern}/; output:\n{self.output_unlocked()}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"{self.name} printed no line matching /{regex.pattern}/ in {timeout:g} s; "
                                       f"output:\n{self.output_unlocked()}")
                self._condition.wait(min(left, 0.5))

    def output_unlocked(self) -> str:
        return "\n".join(self._lines)

    def terminate(self, timeout: float = 10.0) -> int:
        """SIGTERM, wait up to ``timeout`` s, then SIGKILL; returns the exit code (negative: signal)."""
        if self.process.poll() is None:
            try:
                os.kill(self.process.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                # Ask for a traceback of every thread first (nodes register faulthandler on SIGUSR1), so the
                # output says where it hung, then kill.
                if _catches(self.process.pid, signal.SIGUSR1):
                    try:
                        os.kill(self.process.pid, signal.SIGUSR1)
                        self.process.wait(timeout=1.0)
                    except (ProcessLookupError, subprocess.TimeoutExpired):
                        pass
                self.process.kill()
                self.process.wait()
        self._reader.join(timeout=5)
        _LIVE.discard(self)
        return self.process.returncode

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the process to exit by itself (subprocess.TimeoutExpired after ``timeout``)."""
        code = self.process.wait(timeout=timeout)
        self._reader.join(timeout=5)
        _LIVE.discard(self)
        return code

    def __enter__(self) -> NodeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.terminate()


def start_node(executable: str, *, params_file: str | Path | None = None,
               parameters: Mapping[str, bool | int | float | str] | None = None, namespace: str | None = None,
               node_name: str | None = None, extra_args: Iterable[str] = (), **kwargs) -> NodeProcess:
    """Start ``<prefix>/lib/uav_harvest/<executable>`` with the given ROS arguments."""
    args = [*extra_args, *ros_arguments(params_file=params_file, parameters=parameters, namespace=namespace,
                                        node_name=node_name)]
    name = kwargs.pop("name", None) or (f"{namespace.strip('/')}/{executable}" if namespace else executable)
    return NodeProcess(executable, args, name=name, **kwargs)


class ProcessGroup:
    """Nodes started together and stopped together (in reverse order), e.g. one mission's graph.

    ``env`` is laid over this process's environment for every node the group starts (e.g. the graph's
    ``ROS_DOMAIN_ID``); an ``env`` given to :meth:`start` wins over both.
    """

    def __init__(self, env: Mapping[str, str] | None = None) -> None:
        self.processes: list[NodeProcess] = []
        self.env = dict(env or {})

    def start(self, executable: str, **kwargs) -> NodeProcess:
        if self.env:
            kwargs["env"] = {**os.environ, **self.env, **(kwargs.get("env") or {})}
        process = start_node(executable, **kwargs)
        self.processes.append(process)
        return process

    def terminate_all(self, timeout: float = 10.0) -> dict[str, int]:
        """SIGTERM every process at once, then wait for each (SIGKILL after ``timeout``)."""
        for process in self.processes:
            if process.running():
                try:
                    os.kill(process.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        codes = {}
        for process in reversed(self.processes):
            codes[process.name] = process.terminate(timeout)
        return codes

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc: object) -> None:
        self.terminate_all()


@atexit.register
def _stop_leftovers() -> None:
    for process in list(_LIVE):
        process.terminate(timeout=5)
