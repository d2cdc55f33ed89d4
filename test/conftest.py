"""Test-session settings shared by every test: loopback-only DDS, a private ROS domain, a private cache."""
from __future__ import annotations

import contextlib
import os
import random
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

# Shared test helpers import as the package ``support`` from test/ (``from support.ros import msgs``).
sys.path.insert(0, str(Path(__file__).resolve().parent))

import uav_harvest  # noqa: F401  (pins ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST for this process and its children)
from uav_harvest.ros.graph import mission_domain

# A domain of our own per test module, so parallel runs (two clones, CI beside a developer, pytest-xdist's
# workers) never cross-talk. Fast DDS accepts 0..232 on Linux; stay in 1..101 so participant ports fit.
_PINNED_DOMAIN = os.environ.get("UAV_HARVEST_TEST_DOMAIN_ID")
os.environ["ROS_DOMAIN_ID"] = _PINNED_DOMAIN or str(random.SystemRandom().randint(1, 101))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("UAV_HARVEST_NETWORK", None)
# The exported ROS_DOMAIN_ID is the test module's, for the nodes a test starts; a `uav-harvest mission` a test runs
# takes a free domain of its own all the same (a test of the exported domain's honouring unsets this).
os.environ["UAV_HARVEST_OWN_DOMAIN"] = "1"
os.environ.setdefault("MPLBACKEND", "Agg")


_modules_seen = 0


@contextlib.contextmanager
def _module_domain() -> Iterator[int]:
    """A pinned start (UAV_HARVEST_TEST_DOMAIN_ID) counts up one domain a module; otherwise a free domain
    is reserved by domain_coordinator's port lock for the module's lifetime, the way the CLI reserves one
    for each mission graph, so no other worker, clone or mission on this machine can take it meanwhile."""
    global _modules_seen
    _modules_seen += 1
    if _PINNED_DOMAIN:
        yield (int(_PINNED_DOMAIN) - 2 + _modules_seen) % 101 + 1
        return
    with mission_domain() as domain:
        yield domain


@pytest.fixture(autouse=True, scope="module")
def domain_per_module():
    """Each test module runs in a DDS domain of its own: nodes a test module starts, and the DDS state
    they leave behind (a killed participant, shared-memory ports), never meet another module's graph.
    Module-scoped, so module fixtures start in the same domain."""
    with _module_domain() as domain, pytest.MonkeyPatch.context() as patch:
        patch.setenv("ROS_DOMAIN_ID", str(domain))
        yield domain


@pytest.fixture(autouse=True, scope="session")
def isolated_cache(tmp_path_factory):
    """Point UAV_HARVEST_CACHE (shadowing tables, ...) at a per-session folder, never at ~/.cache."""
    with pytest.MonkeyPatch.context() as patch:
        path = tmp_path_factory.mktemp("uav_harvest_cache")
        patch.setenv("UAV_HARVEST_CACHE", str(path))
        yield path


@pytest.fixture()
def unshipped_map(tmp_path) -> Path:
    """A copy of manhattan32 under another name, so no policy ships for it: what a user's own map is."""
    from uav_harvest.sim.maps import bundled_maps_dir

    source = bundled_maps_dir()
    (tmp_path / "manhattan32.txt").write_text((source / "manhattan32.txt").read_text())
    text = (source / "manhattan32.yaml").read_text().replace("name: manhattan32", "name: my-city", 1)
    path = tmp_path / "my-city.yaml"
    path.write_text(text)
    return path


#: No test is rerun by default: a graph test that fails is a failure. A test that works around a known race
#: carries ``@pytest.mark.race("what races")`` and runs once more when it fails (the reason shows in the rerun's
#: report). ``UAV_HARVEST_GRAPH_RERUNS=0`` turns that rerun off too (``.ci/run`` runs the start-gate, MAVLink and
#: graph tests so once more); the summary counts the reruns.
RACE_RERUNS = int(os.environ.get("UAV_HARVEST_GRAPH_RERUNS", "1"))


def pytest_configure(config):
    config.addinivalue_line("markers", "race(reason): works around the named race with one rerun when it fails")


def pytest_collection_modifyitems(config, items):
    for item in items:
        race = item.get_closest_marker("race")
        if race is not None:
            if not race.args or not str(race.args[0]).strip():
                raise pytest.UsageError(f"{item.nodeid}: @pytest.mark.race needs the race it works around")
            item.add_marker(pytest.mark.flaky(reruns=RACE_RERUNS, reruns_delay=2))


# What made a graph test fail before its rerun passed: pytest-rerunfailures lists the rerun but not its failure,
# which is the one thing needed to tell a timing flake from a bug. Kept here (also from xdist workers, whose
# reports reach the controller) and printed, trimmed, in the terminal summary.
_RERUN_FAILURES: list[tuple[str, str]] = []
RERUN_TEXT_CHARS = 4000


def pytest_runtest_logreport(report):
    if report.outcome == "rerun" and report.longrepr is not None:
        _RERUN_FAILURES.append((report.nodeid, str(report.longrepr)[-RERUN_TEXT_CHARS:]))


def pytest_terminal_summary(terminalreporter):
    terminalreporter.write_line(f"graph test reruns: {len(_RERUN_FAILURES)}")
    for nodeid, text in _RERUN_FAILURES:
        terminalreporter.write_sep("-", f"failure before the rerun: {nodeid}")
        terminalreporter.write_line(text)
