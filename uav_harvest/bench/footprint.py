"""What a drone's policy costs: resident memory, start-up time to the first decision, decision latency and the
installed size of its Python dependencies, for the torch-free ONNX path and for today's torch path, and the
resident growth of one policy that swaps in many learner versions (``uav-harvest bench policy``).

Each path runs in a fresh process (``python -m uav_harvest.bench.footprint``, :func:`main`) that does what a
policy node process does up to and after its first decision: it imports the policy node's module
(``uav_harvest.nodes.policy``: rclpy, the messages, the node's code), builds the ``dqn`` kind of the map's
shipped policy and decides for one UAV of a seeded mission, then times ``decisions`` more decisions (observation
build and forward pass, as the node's ``decide``) on the states of a mission flown by them. It creates no ROS
context and no DDS participant: those cost both paths alike. Paths:

* ``onnx``: :class:`~uav_harvest.policy.per_uav.DqnUavPolicy` as the node builds it (ONNX Runtime, no torch: the
  worker is started with an import hook that refuses torch, so the measurement cannot use it by accident);
* ``torch``: what the node did before it was torch-free: torch imported with one thread and without oneDNN,
  the safetensors policy loaded into the torch network (:func:`~uav_harvest.policy.spec.load_policy_spec`),
  exported to ONNX Runtime and checked on the probe in the same precision, and its ``decide``.

Resident memory is the process's ``VmRSS`` after the timed decisions and its peak ``VmHWM``
(``/proc/self/status``); start-up is the wall time from the process's start (``/proc/self/stat``) to the end
of its first decision. The swap test (``swap``) makes ``versions`` distinct ONNX versions of the shipped
policy (one bias of the last layer shifted per version, with the onnx package: no torch) and swaps each into
one ``dqn`` policy between two decisions, as the node does with the learner's versions, reporting the
resident memory after ``warmup`` versions and after the last.

The installed size is the sum of the files each installed distribution's ``RECORD`` lists, in this
interpreter's environment, over the distributions ``requirements/drone.txt`` names and what they require
(``drone``), and those plus torch and safetensors (``torch``, what a torch policy node needs besides), both
without numpy and PyYAML, which a drone's venv takes from apt (``--system-site-packages``). These are the
sizes of this machine's wheels (x86-64 here); docs/real-drones.md gives the aarch64 ones, measured with
``pip install --target`` for that platform.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np

from uav_harvest.policy.onnx_file import read_onnx_policy
from uav_harvest.policy.per_uav import DqnUavPolicy
from uav_harvest.policy.shipped import shipped_onnx_path, shipped_policy_path
from uav_harvest.policy.spec import load_policy_spec
from uav_harvest.sim.maps import load_map
from uav_harvest.sim.scenario import ScenarioSpec, batch_from_scenarios, sample_scenario
from uav_harvest.sim.types import Action
from uav_harvest.sim.world import World

#: The Python dependencies of a drone (requirements/drone.txt), beside ROS 2 and apt's numpy and PyYAML.
DRONE_REQUIREMENTS = Path(__file__).resolve().parents[2] / "requirements" / "drone.txt"

#: sitecustomize.py of the ``onnx`` worker: torch cannot be imported there.
_NO_TORCH = '''import sys


class _NoTorch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ImportError(f"torch is refused in this process (bench footprint): {name}")
        return None


sys.meta_path.insert(0, _NoTorch())
'''


def _status_kib(field: str) -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(f"{field}:"):
            return int(line.split()[1])
    return 0


def resident_mb() -> float:
    """This process's resident memory (``VmRSS``), MB (10^6 bytes)."""
    return _status_kib("VmRSS") * 1024 / 1e6


def process_age_s() -> float:
    """Wall seconds since this process started (``/proc/self/stat`` start time against the boot time)."""
    ticks = os.sysconf("SC_CLK_TCK")
    fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
    start_after_boot = int(fields[19]) / ticks  # field 22 of stat(5): starttime
    boot = next(int(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                if line.startswith("btime"))
    return time.time() - (boot + start_after_boot)


def _build(path: str, map_name: str, precision: str):
    """The decider of a path: ``decide(state, uav) -> (action, q)``."""
    if path == "onnx":
        policy = DqnUavPolicy(map=map_name, precision=precision)
        return policy.decide, policy.current.policy.precision_in_use
    import torch  # deferred: torch (the torch path is what is measured)

    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False
    grid_map = load_map(map_name)
    policy = load_policy_spec(str(shipped_policy_path(grid_map)), grid_map, precision=precision)
    return policy.decide, policy.precision_in_use


def _footprint(path: str, map_name: str, precision: str, decisions: int, seed: int) -> dict:
    # What a policy node process holds, so the measurement counts it; the parent (bench policy) never loads it.
    import uav_harvest.nodes.policy  # noqa: F401  # deferred: rclpy, the messages, the node

    decide, precision_in_use = _build(path, map_name, precision)
    grid_map = load_map(map_name)
    world = World(grid_map)
    state = world.reset([sample_scenario(grid_map, ScenarioSpec(num_uavs=3), seed)])
    decide(state, 0)
    first_decision_s = process_age_s()
    timings: list[int] = []
    clock = time.perf_counter_ns
    missions = 0
    while len(timings) < decisions:
        requested = np.full(state.uav_mask.shape, Action.HOVER, dtype=np.int8)
        for uav in np.flatnonzero(state.uav_active[0]):
            start = clock()
            requested[0, uav] = decide(state, int(uav))[0]
            timings.append(clock() - start)
        state = world.step(requested).state
        if state.done[0]:
            missions += 1
            state = world.reset([sample_scenario(grid_map, ScenarioSpec(num_uavs=3), seed + missions)])
    values = np.asarray(timings[:decisions], dtype=np.float64) / 1e6
    return {"path": path, "precision_in_use": precision_in_use, "first_decision_s": first_decision_s,
            "rss_mb": resident_mb(), "peak_rss_mb": _status_kib("VmHWM") * 1024 / 1e6,
            "decision_p50_ms": float(np.percentile(values, 50)), "decision_p99_ms": float(np.percentile(values, 99)),
            "decisions": int(values.size), "torch_loaded": "torch" in sys.modules}


def _swap(map_name: str, versions: int, warmup: int, seed: int) -> dict:
    import onnx  # deferred: onnx (only the swap worker builds versions with it)
    from onnx import numpy_helper  # deferred: onnx

    grid_map = load_map(map_name)
    base = onnx.load_model_from_string(shipped_onnx_path(grid_map).read_bytes())
    # The last layer's bias (the smallest initializer of 6 values): shifted per version, so every version differs.
    bias = min((tensor for tensor in base.graph.initializer if list(tensor.dims) == [6]), key=lambda t: t.name)
    original = numpy_helper.to_array(bias).copy()
    policy = DqnUavPolicy(map=map_name, wait_for_weights=True)
    state = batch_from_scenarios([sample_scenario(grid_map, ScenarioSpec(num_uavs=3), seed)])
    samples: list[tuple[int, float]] = []
    rss_after_warmup = None
    started = time.perf_counter()
    for version in range(versions):
        bias.CopyFrom(numpy_helper.from_array((original + np.float32(version * 1e-4)).astype(np.float32), bias.name))
        data = base.SerializeToString()
        policy.swap_in(read_onnx_policy(data, f"version {version}", grid_map), version, version * 100)
        del data
        policy.decide(state, version % 3)  # a decision between two swaps, as in a node
        if version + 1 == warmup:
            rss_after_warmup = resident_mb()
        if version % max(1, versions // 20) == 0 or version + 1 == versions:
            samples.append((version + 1, resident_mb()))
    final = resident_mb()
    warm = rss_after_warmup if rss_after_warmup is not None else samples[0][1]
    return {"versions": versions, "warmup_versions": warmup, "rss_after_warmup_mb": warm, "rss_final_mb": final,
            "rss_growth_mb": final - warm, "seconds_per_version": (time.perf_counter() - started) / versions,
            "rss_samples": samples, "torch_loaded": "torch" in sys.modules}


def _worker_env(folder: Path) -> dict[str, str]:
    (folder / "sitecustomize.py").write_text(_NO_TORCH)
    paths = [str(folder), *filter(None, [os.environ.get("PYTHONPATH", "")])]
    return {**os.environ, "PYTHONPATH": os.pathsep.join(paths), "OMP_NUM_THREADS": "1"}


def run_worker(arguments: list[str], torch_free: bool, timeout_s: float = 900.0) -> dict:
    """Run ``python -m uav_harvest.bench.footprint ARGUMENTS`` (torch refused with ``torch_free``); its JSON."""
    with tempfile.TemporaryDirectory(prefix="uav_harvest_footprint_") as folder:
        env = _worker_env(Path(folder)) if torch_free else {**os.environ, "OMP_NUM_THREADS": "1"}
        result = subprocess.run([sys.executable, "-m", "uav_harvest.bench.footprint", *arguments], env=env,
                                capture_output=True, text=True, timeout=timeout_s)
    if result.returncode != 0:
        raise RuntimeError(f"footprint worker {' '.join(arguments)} failed: {result.stderr.strip()[-2000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def node_footprint(path: str, map_name: str, precision: str, decisions: int, seed: int = 0) -> dict:
    """:func:`_footprint` of ``path`` (onnx | torch) in a fresh process (onnx: with torch refused)."""
    return run_worker(["footprint", path, map_name, precision, str(decisions), str(seed)], torch_free=path == "onnx")


def swap_footprint(map_name: str, versions: int, warmup: int, seed: int = 0) -> dict:
    """:func:`_swap` in a fresh torch-free process."""
    return run_worker(["swap", map_name, str(versions), str(warmup), str(seed)], torch_free=True,
                      timeout_s=max(900.0, versions * 2.0))


# --- installed sizes ---------------------------------------------------------------------------------------


def _canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def requirement_names(path: Path = DRONE_REQUIREMENTS) -> list[str]:
    """The distributions a requirements file pins (names only)."""
    names = []
    for line in path.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            names.append(_canonical(re.split(r"[<>=!~;\[ ]", line, maxsplit=1)[0]))
    return names


def _closure(names: list[str]) -> dict[str, metadata.Distribution]:
    """The installed distributions ``names`` and, transitively, what they require (without extras)."""
    found: dict[str, metadata.Distribution] = {}
    todo = list(names)
    while todo:
        name = _canonical(todo.pop())
        if name in found:
            continue
        try:
            distribution = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        found[name] = distribution
        for requirement in distribution.requires or []:
            if "extra ==" in requirement:
                continue
            todo.append(re.split(r"[<>=!~;\[ (]", requirement.strip(), maxsplit=1)[0])
    return found


def _installed_bytes(distribution: metadata.Distribution) -> int:
    total = 0
    for file in distribution.files or []:
        try:
            total += Path(distribution.locate_file(file)).stat().st_size
        except OSError:
            pass
    return total


#: What apt gives a drone's venv (``--system-site-packages``): not counted in its installed size.
APT_PROVIDED = ("numpy", "pyyaml")


def installed_sizes(extra: tuple[str, ...] = ("torch", "safetensors")) -> dict:
    """MB installed here of the drone's distributions and what they require, without :data:`APT_PROVIDED`
    (``drone_install_mb``; ``drone_install_with_apt_mb`` with them), and of those plus ``extra`` (the torch
    path, ``torch_install_mb``, also without what apt provides)."""
    drone = _closure(requirement_names())
    with_torch = _closure([*drone, *extra])

    def megabytes(found: dict, apt: bool = False) -> float:
        return sum(_installed_bytes(found[name]) for name in found if apt or name not in APT_PROVIDED) / 1e6

    return {"drone_install_mb": megabytes(drone), "drone_install_with_apt_mb": megabytes(drone, apt=True),
            "drone_distributions": sorted(name for name in drone if name not in APT_PROVIDED),
            "torch_install_mb": megabytes(with_torch),
            "torch_distributions": sorted(name for name in with_torch if name not in APT_PROVIDED)}


def main(argv: list[str] | None = None) -> int:
    arguments = list(sys.argv[1:] if argv is None else argv)
    if arguments[:1] == ["footprint"]:
        path, map_name, precision, decisions, seed = arguments[1:]
        report = _footprint(path, map_name, precision, int(decisions), int(seed))
    elif arguments[:1] == ["swap"]:
        map_name, versions, warmup, seed = arguments[1:]
        report = _swap(map_name, int(versions), int(warmup), int(seed))
    else:
        print("usage: python -m uav_harvest.bench.footprint footprint|swap ...", file=sys.stderr)
        return 2
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
