"""One mission graph as OS processes: recorder, safety_controller, one policy per UAV, world_sim.

Used by ``uav-harvest mission``, ``uav-harvest bench mission`` and the tests. The nodes start from the
installed executables (``<prefix>/lib/uav_harvest/<exe>``) in the graph's namespace (``/sim<k>`` or
the root), the recorder and the safety controller first so that nothing of the mission is missed, then
the policies, then world_sim, which starts the mission at once (autostart) and steps in lockstep.

Isolation: a graph runs in the DDS domain ``GraphConfig.domain_id`` (every node gets it as
``ROS_DOMAIN_ID``); :func:`mission_domain` hands out a free one (a port lock, as launch_testing does),
so two missions on one machine never see each other's topics. Boundedness: :meth:`MissionGraph.wait_done`
watches the world node's progress lines (``mission <id> at step <n>``, at most one a second) and raises
:class:`MissionStalled` when no step came for ``stall_s``.

With telemetry ``fake`` or ``bag`` the world is the telemetry_bridge instead of world_sim, and one
fake_vehicle per UAV (namespace ``/uav<i>``) starts with the policies: at the scenario's start cell,
following the bridge's setpoints (``fake``), or flying a recorded bag's trajectory (``bag``). With
``mavlink`` one mavlink_vehicle per UAV starts instead, on the UAV's MAVLink URL, or (no URLs) on an
``uav-harvest mavlink-emulator`` of its own (PX4 and ArduPilot alternating) booted at the start cell.

Mission time: with world_sim (telemetry ``sim``) every node of a root graph gets ``use_sim_time:=true``
and reads its ROS time from world_sim's ``/clock``, so every stamp is mission time
(:mod:`uav_harvest.ros.clock`); under a namespace world_sim's clock is ``<ns>/clock`` (remap ``/clock``
to follow it). The telemetry bridge and the vehicles keep real time.

Composed (``GraphConfig.composed``): the same nodes, in the same order and with the same parameters, as
nodes of one ``composed_mission`` process on one executor (:mod:`uav_harvest.ros.composition`).
"""
from __future__ import annotations

import contextlib
import os
import random
import re
import signal
import socket
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from domain_coordinator import domain_id as _free_domain_id
from domain_coordinator.impl import PORT_BASE as _DOMAIN_PORT_BASE

from uav_harvest.errors import UserInputError
from uav_harvest.ros.composition import COMPOSED_EXECUTABLE, UP_PATTERN, GraphNode, graph_arguments
from uav_harvest.ros.processes import NodeProcess, ProcessGroup
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import load_scenario_file, sample_scenario

BASELINE_POLICIES = ("greedy", "random")
TELEMETRY_SOURCES = ("sim", "fake", "bag", "mavlink")
#: Highest ROS_DOMAIN_ID Fast DDS accepts on Linux (participant ports must fit below 65536).
MAX_DOMAIN_ID = 232
#: Default watchdog: a mission with no step progress for this long (s) is stalled. Lockstep simulation
#: steps in milliseconds (the first step waits for discovery); real vehicles (fake, bag) step in real
#: time and may wait for poses (the bridge's start and step timeouts), so they get longer.
STALL_S = {"sim": 60.0, "fake": 180.0, "bag": 180.0, "mavlink": 180.0}
#: ``uav-harvest mavlink-emulator`` arguments of an emulated mission's vehicles (telemetry mavlink, no URLs):
#: fast, like the fake vehicles of config/<map>.yaml, so a mission takes seconds per ten steps.
EMULATED_VEHICLE = ("--speed", "40", "--climb", "10", "--descent", "8", "--lag", "0.05", "--gain", "8")
#: The emulated autopilots alternate, so every emulated mission of two or more UAVs flies both conventions.
EMULATED_AUTOPILOTS = ("px4", "ardupilot")
_EMULATOR_UP = re.compile(r"is up: .* listening on udpin:127\.0\.0\.1:(?P<port>\d+)")


def check_domain_id(value: int) -> int:
    if not 0 <= value <= MAX_DOMAIN_ID:
        raise UserInputError(f"--domain-id must be 0..{MAX_DOMAIN_ID} (a ROS_DOMAIN_ID), got {value}")
    return value


class _RandomStart:
    """domain_coordinator selector: 1..100 from a random start, so independent users rarely try the same first."""

    def __init__(self) -> None:
        self.value = random.SystemRandom().randrange(100)

    def __call__(self) -> int:
        self.value += 1
        return self.value % 100 + 1


#: ``UAV_HARVEST_OWN_DOMAIN=1``: every mission takes a free domain of its own even where ROS_DOMAIN_ID is
#: exported (a shell that exports it for other ROS 2 work; the test suite, whose nodes use the exported one).
OWN_DOMAIN_VARIABLE = "UAV_HARVEST_OWN_DOMAIN"


def exported_domain(environ: dict[str, str] | None = None) -> int | None:
    """The ROS_DOMAIN_ID the user exported (None: none, or ``UAV_HARVEST_OWN_DOMAIN=1``); one line if invalid."""
    environ = os.environ if environ is None else environ
    if environ.get(OWN_DOMAIN_VARIABLE, "").strip().lower() in {"1", "true", "yes", "on"}:
        return None
    text = environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return None
    if not text.isdigit() or not 0 <= int(text) <= MAX_DOMAIN_ID:
        raise UserInputError(f"ROS_DOMAIN_ID={text} (exported): must be 0..{MAX_DOMAIN_ID}; unset it for a free "
                             "domain of the mission's own")
    return int(text)


def _hold_domain(domain: int) -> socket.socket | None:
    """Take ``domain``'s port lock, the one domain_coordinator takes for the domains it hands out (a TCP port
    bound, never listening); None where another process of this machine holds it."""
    lock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        lock.bind(("", _DOMAIN_PORT_BASE + domain))
    except OSError:
        lock.close()
        return None
    return lock


@contextlib.contextmanager
def mission_domain(requested: int | None = None, what: str = "--domain-id") -> Iterator[int]:
    """The DDS domain of one graph: ``requested`` (reserved by the same port lock, so a domain that a live
    mission of this machine holds is refused in one line), else a free one (1..100), reserved by a port
    lock for the duration of the ``with`` (``domain_coordinator``). ``what`` names where ``requested`` came from."""
    if requested is not None:
        check_domain_id(requested)
        lock = _hold_domain(requested)
        if lock is None:
            raise UserInputError(
                f"{what} {requested}: ROS domain {requested} is held by a live mission (or test run) of this "
                "machine, whose topics would mix with this one's; choose another domain or leave the choice "
                "to the mission")
        try:
            yield requested
        finally:
            lock.close()
        return
    raised: BaseException | None = None
    with _free_domain_id(_RandomStart()) as domain:
        # domain_coordinator retries on an OSError thrown into its generator: keep the body's errors out of it.
        try:
            yield domain
        except BaseException as error:
            raised = error
    if raised is not None:
        raise raised


@dataclass
class GraphConfig:
    """What one mission graph flies; scenario values of 0 are sampled from the map's ranges."""

    map: str = "manhattan32"
    params_file: Path | None = None  # ROS 2 params file for every node (None: the nodes' defaults)
    uavs: int = 3
    devices: int = 10
    flight_time: int = 0
    data: float = 0.0
    seed: int = 1
    policy: str = "greedy"  # greedy | random | path of a DQN policy/checkpoint | "dqn" (shipped)
    namespace: str = ""  # "" = root graph, else e.g. /sim0
    bag_dir: Path | None = Path("bags")  # None: no recorder
    mode: str = "lockstep"
    safety_timeout_s: float | None = None  # None: the params file's / node default
    return_reserve: int | None = None  # safety_controller's low-battery return; None: the params file's (off)
    publish_viewer: bool = True
    mission_timeout_s: float = 0.0
    world_parameters: dict[str, Any] = field(default_factory=dict)  # extra world_sim parameters
    telemetry: str = "sim"  # sim: world_sim; fake / bag: telemetry_bridge and one fake_vehicle per UAV
    replay_bag: Path | None = None  # telemetry bag: the recorded mission the vehicles fly
    scenario_file: Path | None = None  # telemetry_bridge: fly this scenario (JSON/YAML) instead of sampling
    bridge_parameters: dict[str, Any] = field(default_factory=dict)  # extra telemetry_bridge parameters
    vehicle_parameters: dict[str, Any] = field(default_factory=dict)  # extra fake_vehicle parameters
    mavlink_urls: tuple[str, ...] = ()  # telemetry mavlink: one MAVLink URL per UAV; () = emulated autopilots
    emulator_arguments: dict[int, tuple[str, ...]] = field(default_factory=dict)  # extra per emulated UAV
    domain_id: int | None = None  # ROS_DOMAIN_ID of every node; None: inherited from this process
    composed: bool = False  # every node in one composed_mission process, on one executor
    step_probe: Path | None = None  # a step_probe node writing this file (bench mission's wall clock)

    def environment(self) -> dict[str, str]:
        """What every node of the graph gets on top of this process's environment."""
        return {} if self.domain_id is None else {"ROS_DOMAIN_ID": str(self.domain_id)}

    def policy_parameters(self) -> dict[str, Any]:
        if self.policy in BASELINE_POLICIES:
            return {"kind": self.policy}
        if self.policy == "dqn":
            return {"kind": "dqn", "map": self.map}
        return {"kind": "dqn", "map": self.map, "checkpoint": str(Path(self.policy).resolve())}

    @property
    def world_state_readers(self) -> int:
        """The /world_state readers the graph starts, which step 0 waits for (``start_after_readers``): the
        policies, the safety controller, the recorder and the step probe. A reader that matched late would
        meet the mission under way (:mod:`uav_harvest.ros.start_gate`)."""
        return self.uavs + self.request_readers

    @property
    def request_readers(self) -> int:
        """The readers of each UAV's action requests the graph starts, which its policy waits for before it
        reads /world_state (``request_readers``): the safety controller, the recorder and the step probe."""
        return 1 + (self.bag_dir is not None) + (self.step_probe is not None)

    def world_sim_parameters(self) -> dict[str, Any]:
        parameters: dict[str, Any] = {
            "map": self.map, "seed": self.seed, "uavs": self.uavs, "devices": self.devices,
            "flight_time": self.flight_time, "data": float(self.data), "mode": self.mode,
            "policy": self.policy, "publish_viewer": self.publish_viewer, "autostart": True,
            "mission_timeout_s": float(self.mission_timeout_s),
            "start_after_readers": self.world_state_readers,
        }
        parameters.update(self.world_parameters)
        return parameters

    def telemetry_bridge_parameters(self) -> dict[str, Any]:
        parameters: dict[str, Any] = {
            "map": self.map, "seed": self.seed, "uavs": self.uavs, "devices": self.devices,
            "flight_time": self.flight_time, "data": float(self.data), "policy": self.policy,
            "publish_viewer": self.publish_viewer, "mission_timeout_s": float(self.mission_timeout_s),
            "scenario_file": str(Path(self.scenario_file).resolve()) if self.scenario_file else "",
            "start_after_readers": self.world_state_readers,
        }
        parameters.update(self.bridge_parameters)
        return parameters

    def mavlink_vehicle_parameters(self, uav: int, grid_map: Any, scenario: Any, port: int | None) -> dict[str, Any]:
        """UAV ``uav``'s mavlink_vehicle: its URL; emulated (``port``): the emulator's, origin at the start cell
        (an emulator's local origin is where it boots). Real vehicles take their origin from the params file."""
        if port is None:
            return {"uav_id": uav, "url": self.mavlink_urls[uav]}
        x, y = (float(v) * grid_map.cell_size for v in scenario.start_cells[uav])
        return {"uav_id": uav, "url": f"udpout:127.0.0.1:{port}", "origin_east": x, "origin_north": y}

    def fake_vehicle_parameters(self, uav: int, grid_map: Any, scenario: Any) -> dict[str, Any]:
        """Parameters of UAV ``uav``'s fake vehicle: at its start cell, or replaying the bag."""
        if self.telemetry == "bag":
            parameters: dict[str, Any] = {"uav_id": uav, "replay_bag": str(Path(self.replay_bag).resolve())}
        else:
            x, y = (float(v) * grid_map.cell_size for v in scenario.start_cells[uav])
            parameters = {"uav_id": uav, "start_x": x, "start_y": y}
        parameters.update(self.vehicle_parameters)
        return parameters

    def flown_scenario(self) -> tuple[Any, Any]:
        """(GridMap, Scenario) the telemetry_bridge will fly: the scenario file's, else sampled as world_sim does."""
        from uav_harvest.ros import convert  # deferred: uav_harvest_msgs

        grid_map = load_map(self.map)
        if self.scenario_file:
            return grid_map, load_scenario_file(str(self.scenario_file), grid_map)
        request = convert.autostart_request({"seed": self.seed, "uavs": self.uavs, "devices": self.devices,
                                             "data": self.data, "flight_time": self.flight_time})
        return grid_map, sample_scenario(grid_map, convert.scenario_spec_from_request(request, grid_map), request.seed)


@dataclass
class MissionOutcome:
    mission_id: str
    bag: Path | None
    summary_line: str
    wall_s: float  # from world_sim's start of the mission to its end (world_sim's own clock)
    first_step_ms: float
    step_ms: float  # mean per step after the first


#: Exit code of ``mission`` and ``train --ros`` when a node of the graph died (ended on its own, by a signal or an
#: error) before the end: one line names the node, its exit code and the last step (docs/reliability.md).
NODE_DIED_EXIT_CODE = 4
#: How often (s) :meth:`MissionGraph.wait_done` looks whether every node of the graph still runs.
NODE_POLL_S = 0.25


def exit_code_text(code: int | None) -> str:
    """``code 1``, or ``code -9 (SIGKILL)`` for a process a signal ended."""
    if code is not None and code < 0:
        try:
            return f"code {code} ({signal.Signals(-code).name})"
        except ValueError:
            pass
    return f"code {code}"


class NodeDied(RuntimeError):
    """A node process of the graph ended on its own: before the end of the mission, or (the recorder) before
    it closed the bag (``outcome``: the finished mission then), or during start-up (``step`` None)."""

    def __init__(self, name: str, code: int | None, step: int | None, outcome: MissionOutcome | None = None,
                 starting: bool = False) -> None:
        self.name, self.code, self.step, self.outcome, self.starting = name, code, step, outcome, starting
        super().__init__(self.describe(step))

    def describe(self, step: int | None) -> str:
        """One line: the node, its exit code and where the mission was (``step``: the last one known)."""
        if self.starting:
            where = "while the graph started"
        elif self.outcome is not None:
            where = f"after the mission's end at step {step}, before it closed the bag"
        else:
            where = "before the first step" if step is None else f"at step {step}"
        return f"node {self.name} exited ({exit_code_text(self.code)}) {where}"


class MissionStalled(RuntimeError):
    """No step progress for the watchdog's limit (``step``: the last step seen; None before the first)."""

    def __init__(self, stalled_s: float, step: int | None) -> None:
        where = "before its first step" if step is None else f"at step {step}"
        super().__init__(f"no step progress for {stalled_s:g} s (stalled {where})")
        self.stalled_s = stalled_s
        self.step = step


_DONE = re.compile(r"mission (?P<id>\S+) (?P<how>done|aborted): (?P<steps>\d+) steps in (?P<wall>[0-9.]+) s "
                   r"\(first step (?P<first>[0-9.]+) ms, then (?P<per>[0-9.]+) ms/step\)")
_BAG_CLOSED = re.compile(r"bag (?P<path>\S+) closed")
_PROGRESS = re.compile(r"mission (?P<id>\S+) at step (?P<step>\d+)$")
_RECORDING = re.compile(r"recording mission \S+ to (?P<path>\S+)")


class MissionGraph:
    """Start, watch and stop one mission graph. Use as a context manager: every process ends with it."""

    def __init__(self, config: GraphConfig, group: ProcessGroup | None = None, echo: bool = False) -> None:
        self.config = config
        self.group = group or ProcessGroup(env=config.environment())
        self.echo = echo
        self.world: NodeProcess | None = None
        self.recorder: NodeProcess | None = None
        self.step: int | None = None  # the last step the world node reported (wait_done)
        self.composed_nodes: list[GraphNode] = []  # composed: the nodes the one process builds

    @property
    def nodes(self) -> list[dict[str, Any]]:
        return [{"name": p.name, "pid": p.pid} for p in self.group.processes]

    def _start(self, executable: str, parameters: dict[str, Any], namespace: str) -> NodeProcess | None:
        """Start one node process; composed: note the node for the one process instead (None)."""
        if self.config.telemetry == "sim" and not self.config.namespace:
            parameters = {**parameters, "use_sim_time": True}  # world_sim's /clock: mission time
        if self.config.composed:
            self.composed_nodes.append(GraphNode(executable, namespace, dict(parameters)))
            return None
        return self.group.start(executable, params_file=self.config.params_file, parameters=parameters,
                                namespace=namespace or None, echo=self.echo)

    def _start_composed(self) -> NodeProcess:
        """The one process of a composed graph: every noted node, world node last (as noted)."""
        process = self.group.start(COMPOSED_EXECUTABLE, params_file=self.config.params_file,
                                   extra_args=graph_arguments(self.composed_nodes), echo=self.echo)
        self.recorder = process if self.config.bag_dir is not None else None
        return process

    def start(self, timeout_s: float = 60.0) -> None:
        """Start every node and wait until each has joined; world_sim last (it starts the mission)."""
        config = self.config
        if config.telemetry not in TELEMETRY_SOURCES:
            raise UserInputError(f"telemetry must be one of {', '.join(TELEMETRY_SOURCES)}, got {config.telemetry!r}")
        if config.telemetry == "mavlink" and config.composed:
            raise UserInputError("--composed does not compose mavlink_vehicle: fly --telemetry mavlink without it")
        if config.telemetry == "mavlink" and config.mavlink_urls and len(config.mavlink_urls) != config.uavs:
            raise UserInputError(f"telemetry mavlink: {len(config.mavlink_urls)} URL(s) for {config.uavs} UAVs")
        if config.telemetry != "sim" and config.seed == 0 and not config.scenario_file:
            from uav_harvest.ros.convert import fresh_seed  # deferred: uav_harvest_msgs

            config.seed = fresh_seed()  # the vehicles must start where the bridge's scenario says
        ready = []
        if config.bag_dir is not None:
            self.recorder = self._start("recorder", {"path": str(Path(config.bag_dir).resolve()),
                                                     "viewer_frames": config.publish_viewer}, config.namespace)
            ready.append(self.recorder)
        if config.step_probe is not None:
            ready.append(self._start("step_probe", {"path": str(Path(config.step_probe).resolve()),
                                                    "uavs": config.uavs}, config.namespace))
        safety = {} if config.safety_timeout_s is None else {"timeout_s": float(config.safety_timeout_s)}
        if config.return_reserve is not None:
            safety["return_reserve"] = int(config.return_reserve)
        ready.append(self._start("safety_controller", safety, config.namespace))
        for uav in range(config.uavs):
            ready.append(self._start("policy", {**config.policy_parameters(), "uav_id": uav,
                                                "request_readers": config.request_readers},
                                     f"{config.namespace}/uav{uav}"))
        if config.telemetry != "sim":
            grid_map, scenario = config.flown_scenario()
            for uav in range(scenario.num_uavs):
                if config.telemetry == "mavlink":
                    port = None if config.mavlink_urls else self._start_emulator(uav, timeout_s)
                    ready.append(self._start("mavlink_vehicle",
                                             config.mavlink_vehicle_parameters(uav, grid_map, scenario, port),
                                             f"{config.namespace}/uav{uav}"))
                    continue
                ready.append(self._start("fake_vehicle", config.fake_vehicle_parameters(uav, grid_map, scenario),
                                         f"{config.namespace}/uav{uav}"))
        deadline = time.monotonic() + timeout_s
        for process in ready if not config.composed else ():
            self._wait_up(process, deadline)
        if config.telemetry == "sim":
            self.world = self._start("world_sim", config.world_sim_parameters(), config.namespace)
        else:
            self.world = self._start("telemetry_bridge", config.telemetry_bridge_parameters(), config.namespace)
        if config.composed:
            self.world = self._start_composed()
        self._wait_up(self.world, deadline, UP_PATTERN if config.composed else r"is up")

    def _start_emulator(self, uav: int, timeout_s: float) -> int:
        """Start UAV ``uav``'s ``uav-harvest mavlink-emulator`` on a free port of 127.0.0.1; returns the port."""
        autopilot = EMULATED_AUTOPILOTS[uav % len(EMULATED_AUTOPILOTS)]
        args = ["-m", "uav_harvest.cli", "mavlink-emulator", "--port", "0", "--autopilot", autopilot,
                *EMULATED_VEHICLE, *self.config.emulator_arguments.get(uav, ())]
        name = f"{self.config.namespace}/uav{uav}/mavlink_emulator".strip("/")
        process = NodeProcess(sys.executable, args, name=name, env={**os.environ, **self.group.env}, echo=self.echo)
        self.group.processes.append(process)
        self._wait_up(process, time.monotonic() + timeout_s)
        line = next(line for line in process.lines() if _EMULATOR_UP.search(line))
        return int(_EMULATOR_UP.search(line).group("port"))

    def _wait_up(self, process: NodeProcess, deadline: float, pattern: str = r"is up") -> None:
        try:
            process.wait_for(pattern, max(deadline - time.monotonic(), 0.1))
        except Exception as error:
            try:
                process.wait(timeout=5.0)
            except Exception:
                pass
            output = process.output().strip().splitlines()
            last = output[-1] if output else "(no output)"
            if process.returncode == 2:  # the node refused its input: that line says why
                raise UserInputError(f"{process.name}: {last}") from None
            if process.returncode is not None:
                raise NodeDied(process.name, process.returncode, None, starting=True) from None
            raise RuntimeError(f"{process.name} did not start ({type(error).__name__}); last output: {last}") from None

    def wait_done(self, timeout_s: float = 600.0, stall_s: float = 0.0) -> MissionOutcome:
        """Wait for world_sim to finish the mission (and the recorder to close its bag).

        TimeoutError after ``timeout_s`` in all; :class:`MissionStalled` when the world node reports no new
        step for ``stall_s`` (0: no watchdog); :class:`NodeDied` as soon as any node process of the graph
        ends before the mission's end (or the recorder before it closed the bag). ``self.step`` follows the
        mission meanwhile.
        """
        assert self.world is not None, "start() first"
        started = last_progress = time.monotonic()
        seen = 0
        while True:
            now = time.monotonic()
            if now - started >= timeout_s:
                raise TimeoutError(f"the mission did not finish within {timeout_s:g} s")
            if stall_s > 0 and now - last_progress >= stall_s:
                raise MissionStalled(stall_s, self.step)
            left = min(timeout_s - (now - started), NODE_POLL_S)
            if stall_s > 0:
                left = min(left, stall_s - (now - last_progress))
            try:
                self.world.wait_for(r"mission \S+ (done|aborted): |mission \S+ at step \d+$", max(left, 0.01),
                                    start=seen)
            except TimeoutError:
                pass
            except RuntimeError:  # the world node's output ended: it exited (its last lines are read below)
                pass
            # A node found dead is checked again after the world's lines are read: a done line that came with
            # it (a recorder killed just after the mission's end) is the mission's end.
            dead = self.dead_node()
            lines = self.world.lines()
            for line in lines[seen:]:
                if _DONE.search(line):
                    return self._outcome(line)
                progress = _PROGRESS.search(line)
                if progress and (self.step is None or int(progress.group("step")) > self.step):
                    self.step, last_progress = int(progress.group("step")), time.monotonic()
            seen = len(lines)
            if dead is not None:
                raise NodeDied(dead.name, dead.returncode, self.step)

    def dead_node(self) -> NodeProcess | None:
        """The first node process of the graph (in start order) that has ended, if any."""
        for process in self.group.processes:
            if process.returncode is None and not process._reader.is_alive():
                with contextlib.suppress(Exception):  # output closed: the exit is a moment away
                    process.process.wait(timeout=2.0)
            if process.returncode is not None:
                return process
        return None

    def _outcome(self, line: str) -> MissionOutcome:
        match = _DONE.search(line)
        outcome = MissionOutcome(mission_id=match.group("id"), bag=None, summary_line=line.strip(),
                                 wall_s=float(match.group("wall")), first_step_ms=float(match.group("first")),
                                 step_ms=float(match.group("per")))
        if self.recorder is not None:
            try:
                closed = self.recorder.wait_for(_BAG_CLOSED, 30.0)
            except RuntimeError:  # the recorder ended before it closed the bag: the mission itself is done
                self.step = int(match.group("steps"))
                raise NodeDied(self.recorder.name, self.recorder.wait(timeout=5.0), self.step, outcome) from None
            outcome.bag = Path(_BAG_CLOSED.search(closed).group("path"))
        return outcome

    def reported_step(self) -> int | None:
        """The last step the world node has logged so far (all its output, also what ``wait_done`` has not
        read yet, e.g. after a signal interrupted it); None before the first."""
        if self.world is None:
            return self.step
        steps = [int(m.group("step")) for m in map(_PROGRESS.search, self.world.lines()) if m]
        return max([*steps, *([self.step] if self.step is not None else [])], default=None)

    def last_step(self) -> int | None:
        """The mission's last step: the last WorldState of its bag (what the recorder got, read after the graph
        stopped), else the last step the world node logged (:meth:`reported_step`)."""
        bag = self.bag_path()
        recorded = last_recorded_step(bag) if bag is not None else None
        reported = self.reported_step()
        return recorded if recorded is not None else reported

    def bag_path(self) -> Path | None:
        """The bag the recorder opened for the mission (None: no recorder, or none opened yet)."""
        if self.recorder is None:
            return None
        found = [m for m in map(_RECORDING.search, self.recorder.lines()) if m]
        return Path(found[-1].group("path")) if found else None

    def bag_closed(self) -> bool:
        """Whether the recorder logged that it closed the bag of :meth:`bag_path`."""
        bag = self.bag_path()
        return bag is not None and any(
            (m := _BAG_CLOSED.search(line)) and m.group("path") == str(bag) for line in self.recorder.lines())

    def stop(self, timeout_s: float = 10.0) -> dict[str, int]:
        return self.group.terminate_all(timeout_s)

    def __enter__(self) -> MissionGraph:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


#: WorldState messages decoded from the end of a bag to find its last step (they arrive in step order).
_LAST_STATES = 8


def last_recorded_step(bag: Path) -> int | None:
    """The highest step among the last WorldState messages of the MCAP files of bag ``bag`` (a closed bag or
    one whose recorder was killed: the file is read as a stream up to its first damage); None if none."""
    from mcap.records import Channel, Message, Schema  # deferred: mcap
    from mcap.stream_reader import StreamReader  # deferred: mcap
    from mcap_ros2.decoder import DecoderFactory  # deferred: mcap_ros2

    files = sorted(Path(bag).glob("*.mcap")) if Path(bag).is_dir() else [Path(bag)]
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    last: list[Message] = []
    for path in files:
        try:
            with open(path, "rb") as stream:
                for record in StreamReader(stream, emit_chunks=False).records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = channels.get(record.channel_id)
                        if channel is not None and channel.topic.endswith("/world_state"):
                            last = [*last[-(_LAST_STATES - 1):], record]
        except Exception:  # noqa: BLE001  (a truncated or damaged file: what was read before it counts)
            continue
    steps = []
    factory = DecoderFactory()
    for message in last:
        channel = channels[message.channel_id]
        schema = schemas.get(channel.schema_id)
        if schema is None:
            continue
        try:
            steps.append(int(factory.decoder_for(channel.message_encoding, schema)(message.data).step))
        except Exception:  # noqa: BLE001  (another definition of WorldState: no step to read)
            continue
    return max(steps, default=None)
