"""The bad-input campaign kept as tests: every door of the CLI, probed table by table.

Each probe runs ``uav-harvest`` in-process (:func:`uav_harvest.cli.main`) on one bad input and asserts
what a user is promised: exit code 2, one line on stderr that names the problem (and where), no
traceback, and no input file changed (every file under the probe's input folder, the bundled maps
and the sample bag are hashed before and after). The probes fail before any node starts; a tripwire
on the process launcher turns a probe that would start one into a failure instead of a mission.

Doors: maps, scenario arguments, policy files, bags, telemetry URLs, params files, recipes, numbers
(nan, inf, negative) and names with dots and ``..``. ``DOORS`` is what docs/reliability.md counts.
"""
from __future__ import annotations

import hashlib
import shutil
import struct
import zlib
from pathlib import Path

import pytest
from support.bags import sample_bag
from support.cli import error_lines, run_cli

REPO = Path(__file__).resolve().parents[2]


def png_claiming(path: Path, width: int, height: int) -> None:
    """A PNG of a few dozen bytes whose header claims ``width`` x ``height`` pixels."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 49))
                     + chunk(b"IEND", b""))


def wrong_map_weights(path: Path) -> None:
    """urban50's shipped weights under manhattan32's metadata: the header fits the map, the tensors do not."""
    from safetensors import safe_open
    from safetensors.torch import save_file

    shipped = REPO / "uav_harvest" / "policy" / "shipped"
    with safe_open(str(shipped / "manhattan32.safetensors"), "pt") as ours:
        metadata = ours.metadata()
    with safe_open(str(shipped / "urban50.safetensors"), "pt") as theirs:
        tensors = {name: theirs.get_tensor(name) for name in theirs.keys()}  # noqa: SIM118 (safe_open has no iter)
    save_file(tensors, str(path), metadata=metadata)


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """One folder of bad inputs, shared by every probe (none may change it)."""
    d = tmp_path_factory.mktemp("doors")
    manhattan = (REPO / "maps" / "manhattan32.txt").read_text()
    # maps
    (d / "bad_map.txt").write_text("L..\n.X.\n")
    (d / "ragged.txt").write_text("L..\n..\n")
    (d / "huge.txt").write_text("L" + "." * 200 + "\n")
    png_claiming(d / "bomb.png", 14000, 14000)
    png_claiming(d / "big.png", 12000, 12000)
    (d / "text.png").write_text("hello")
    (d / "syntax_map.yaml").write_text("name: x\nlayout: [1\n")
    (d / "unknown_key.yaml").write_text("name: x\nlayout: city.v2.txt\ncolour: red\n")
    (d / "missing_layout.yaml").write_text("name: x\nlayout: nowhere.txt\n")
    (d / "city.v2.txt").write_text(manhattan)
    (d / "..txt").write_text(manhattan)
    (d / "escape.yaml").write_text('name: "../../escape"\nlayout: city.v2.txt\n')
    (d / "hidden.yaml").write_text("name: .hidden\nlayout: city.v2.txt\n")
    # params files
    (d / "p_syntax.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    seed: [1\n")
    (d / "p_range.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    rate_hz: -2.0\n")
    (d / "p_nan.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    rate_hz: .nan\n")
    (d / "p_inf.yaml").write_text("/**/recorder:\n  ros__parameters:\n    min_free_mb: .inf\n")
    (d / "p_unknown.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    sede: 3\n")
    (d / "p_node.yaml").write_text("/**/nobody:\n  ros__parameters:\n    seed: 3\n")
    (d / "p_list.yaml").write_text("- a\n- b\n")
    (d / "p_type.yaml").write_text("/**/world_sim:\n  ros__parameters:\n    seed: many\n")
    # policy files
    (d / "garbage.safetensors").write_bytes(bytes(range(256)) * 8)
    (d / "garbage.pt").write_bytes(bytes(range(256)) * 8)
    (d / "empty.safetensors").write_bytes(b"")
    shipped = REPO / "uav_harvest" / "policy" / "shipped"
    (d / "cut.safetensors").write_bytes((shipped / "manhattan32.safetensors").read_bytes()[:3000])
    (d / "bad.onnx").write_text("not onnx")
    shutil.copy(shipped / "urban50.safetensors", d / "urban50.safetensors")
    wrong_map_weights(d / "wrong_weights.safetensors")
    # recipes
    (d / "r_syntax.yaml").write_text("phases: [\n")
    (d / "r_unknown.yaml").write_text("name: r\nphases:\n  - run: a\n")
    # bags
    (d / "text.mcap").write_text("x")
    (d / "empty.mcap").write_bytes(b"")
    (d / "nobag").mkdir()
    (d / "b.db3").write_text("x")
    for name in ("badmeta", "cut_bag"):
        shutil.copytree(sample_bag(), d / name)
    (d / "badmeta" / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  version: [1\n")
    [file] = (d / "cut_bag").glob("*.mcap")
    file.write_bytes(file.read_bytes()[:20000])
    return d


# door -> [(argv, what the one line must say)]; {d} is the input folder, {bag} the sample bag.
DOORS: dict[str, list[tuple[list[str], str]]] = {
    "maps": [
        (["map", "info", "{d}/bad_map.txt"], "bad_map.txt: row 2, column 2: unknown character 'X'"),
        (["map", "info", "{d}/ragged.txt"], "ragged rows"),
        (["map", "info", "{d}/huge.txt"], "201 x 1 cells is larger than the supported 128 x 128"),
        (["map", "info", "{d}/bomb.png"], "bomb.png: 14000 x 14000 cells is larger than the supported"),
        (["map", "info", "{d}/big.png"], "big.png: 12000 x 12000 cells is larger than the supported"),
        (["map", "info", "{d}/text.png"], "text.png: not a readable PNG image"),
        (["map", "info", "{d}/syntax_map.yaml"], "syntax_map.yaml: row 3, column 1: invalid YAML"),
        (["map", "info", "{d}/unknown_key.yaml"], "line 3, key 'colour': unknown key"),
        (["map", "info", "{d}/missing_layout.yaml"], "nowhere.txt"),
        (["map", "info", "{d}/nothere.txt"], "map file not found"),
        (["map", "info", "{d}"], "is a directory, not a map file"),
        (["map", "info", "gotham"], "unknown map 'gotham'"),
        (["map", "render", "manhattan32", "{d}/x.bmp"], "unsupported image type '.bmp'"),
        (["mission", "--map", "{d}/bomb.png"], "14000 x 14000 cells"),
        (["evaluate", "--map", "{d}/bad_map.txt"], "row 2, column 2"),
        (["train", "--map", "{d}/huge.txt", "--out", "{d}/run_map", "--steps", "1"], "larger than the supported"),
    ],
    "scenario arguments": [
        (["mission", "--uavs", "99"], "18 landing cells, fewer than the 99 UAVs asked"),
        (["mission", "--devices", "5000"], "fewer than the 5000 devices asked"),
        (["mission", "--uavs", "0"], "--uavs must be at least 1"),
        (["mission", "--return-reserve", "-5"], "--return-reserve must be >= 0 steps (or -1: off)"),
        (["evaluate", "--map", "manhattan32", "--set", "bogus=1"], "unknown scenario parameter 'bogus'"),
        (["evaluate", "--map", "manhattan32", "--set", "uavs=-1"], "uavs must be a whole number >= 1"),
        (["evaluate", "--map", "manhattan32", "--sweep", "bogus"], "--sweep: unknown scenario parameter 'bogus'"),
        (["mission", "--uavs", "x"], "argument --uavs: invalid int value: 'x'"),
        (["mission", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    ],
    "policy files": [
        (["mission", "--policy", "{d}/garbage.safetensors"], "garbage.safetensors: not a readable safetensors"),
        (["mission", "--policy", "{d}/garbage.pt"], "garbage.pt: not a readable checkpoint"),
        (["mission", "--policy", "{d}/empty.safetensors"], "empty.safetensors: not a readable safetensors"),
        (["mission", "--policy", "{d}/cut.safetensors"], "cut.safetensors: not a readable safetensors"),
        (["mission", "--policy", "{d}/bad.onnx"], "bad.onnx: not a readable ONNX model"),
        (["mission", "--policy", "{d}/urban50.safetensors"], "trained on map 'urban50'"),
        (["mission", "--policy", "nosuchpolicy"], "policy 'nosuchpolicy': not one of greedy"),
        (["evaluate", "--map", "manhattan32", "--policy", "{d}/wrong_weights.safetensors"],
         "1 tensor(s) of another shape: head.0.weight is [256, 3233] in the file, [256, 4001] for this map"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_init", "--init-from", "{d}/garbage.pt"],
         "garbage.pt: not a readable checkpoint"),
        (["model", "ship", "{d}/garbage.safetensors", "--map", "manhattan32"], "not a readable safetensors"),
        (["model", "average", "{d}/garbage.safetensors", "{d}/urban50.safetensors", "--map", "manhattan32",
          "--out", "{d}/avg.safetensors"], "not a readable safetensors"),
    ],
    "bags": [
        (["bag", "info", "{d}/text.mcap"], "text.mcap: not an MCAP file"),
        (["bag", "info", "{d}/empty.mcap"], "empty.mcap: empty file, not a bag"),
        (["bag", "info", "{d}/nobag"], "nobag: not a bag (no metadata.yaml and no .mcap file"),
        (["bag", "info", "{d}/b.db3"], "a sqlite3 bag file; give its bag directory"),
        (["bag", "info", "{d}/badmeta"], "metadata.yaml: not a rosbag2 metadata file (invalid YAML at line 3"),
        (["bag", "info", "{d}/nothere"], "nothere: no such bag"),
        (["bag", "repair", "{d}/text.mcap"], "not an MCAP file"),
        (["bag", "repair", "{d}/cut_bag", "-o", "{d}/nowhere/out"], "folder {d}/nowhere does not exist"),
        (["bag", "repair", "{bag}", "-o", "{bag}"], "already exists"),
        (["bag", "repair", "{d}/cut_bag", "-o", "{d}/x", "--in-place"], "-o and --in-place: give one of them"),
        (["replay", "{d}/cut_bag", "--resim"], "the bag is truncated"),
        (["replay", "{d}/badmeta", "--resim"], "not a rosbag2 metadata file"),
        (["replay", "{d}/text.mcap", "--json"], "not an MCAP file"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_bags", "--steps", "0", "--from-bags", "{d}/nobag"],
         "nobag: no bags"),
    ],
    "telemetry URLs": [
        (["mission", "--telemetry", "foo"], "--telemetry must be sim, fake, bag:PATH"),
        (["mission", "--telemetry", "bag:{d}/nothere"], "nothere: no such bag"),
        (["mission", "--telemetry", "bag:{d}/text.mcap"], "not an MCAP file"),
        (["mission", "--telemetry", "bag:{d}/cut_bag"], "the bag is truncated"),
        (["mission", "--telemetry", "mavlink:udp://127.0.0.1:14540"], "bad MAVLink URL 'udp://127.0.0.1:14540'"),
        (["mission", "--telemetry", "mavlink:udpin:127.0.0.1:99999"], "with a port 1..65535"),
        (["mission", "--telemetry", "mavlink:tcp:nohost"], "bad MAVLink URL 'tcp:nohost'"),
        (["mission", "--telemetry", "mavlink:udpin:127.0.0.1:14550"], "1 URL(s) for --uavs 3"),
        (["mission", "--telemetry", "mavlink:udpin:127.0.0.1:14550,udpin:127.0.0.1:14551,udpin:127.0.0.1:14550"],
         "URL 3 (udpin:127.0.0.1:14550) is URL 1 again"),
    ],
    "params files": [
        (["mission", "--config", "{d}/p_syntax.yaml"], "p_syntax.yaml: row 4, column 1: invalid YAML"),
        (["mission", "--config", "{d}/p_range.yaml"], "parameter 'rate_hz' of world_sim: must be > 0, got -2.0"),
        (["mission", "--config", "{d}/p_nan.yaml"], "parameter 'rate_hz' of world_sim: expected a finite number"),
        (["mission", "--config", "{d}/p_inf.yaml"], "parameter 'min_free_mb' of recorder: expected a finite"),
        (["mission", "--config", "{d}/p_unknown.yaml"], "unknown parameter 'sede' for node world_sim"),
        (["mission", "--config", "{d}/p_node.yaml"], "section '/**/nobody' names no node"),
        (["mission", "--config", "{d}/p_list.yaml"], "expected node sections"),
        (["mission", "--config", "{d}/p_type.yaml"], "seed"),
        (["mission", "--config", "{d}/nothere.yaml"], "params file not found"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_cfg", "--config", "{d}/p_list.yaml", "--steps", "1"],
         "expected a mapping of keys to values"),
    ],
    "recipes": [
        (["train", "--map", "manhattan32", "--out", "{d}/run_r1", "--recipe", "nosuchrecipe"],
         "no such recipe file or bundled recipe"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_r2", "--recipe", "{d}/r_syntax.yaml"], "not valid YAML"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_r3", "--recipe", "{d}/r_unknown.yaml"], "not name"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_r4", "--recipe", "{d}/nothere.yaml"],
         "cannot read recipe"),
    ],
    "numbers": [
        *[(["mission", option, value], f"argument {option}: expected a finite number")
          for option in ("--timeout", "--stall-timeout", "--rate", "--data") for value in ("nan", "inf", "-1")],
        (["mission", "--timeout", "0"], "argument --timeout: expected a finite number > 0, got 0"),
        (["mission", "--flight-time", "-1"], "argument --flight-time: expected a whole number >= 0"),
        (["mission", "--seed", "-1"], "--seed must not be negative"),
        (["mission", "--live", "-1"], "the port must be 0..65535"),
        *[(["replay", "{bag}", option, value], f"argument {option}: expected a finite number")
          for option in ("--rate", "--linger") for value in ("nan", "inf", "-1")],
        (["train", "--map", "manhattan32", "--out", "{d}/run_n", "--ros", "--sim-rate", "nan"],
         "argument --sim-rate: expected a finite number >= 0"),
        (["train", "--map", "manhattan32", "--out", "{d}/run_lr", "--learning-rate", "inf"],
         "argument --learning-rate: expected a finite number > 0"),
        (["evaluate", "--map", "manhattan32", "--set", "data=nan"], "data='nan' is not a finite number"),
        (["evaluate", "--map", "manhattan32", "--episodes", "-1"], "--episodes must be at least 1"),
        (["evaluate", "--map", "manhattan32", "--threads", "0"], "--threads must be at least 1"),
        (["map", "render", "manhattan32", "{d}/x.png", "--dpi", "-5"], "--dpi -5: expected 10 to 1200"),
        *[(["mavlink-emulator", option, value], f"argument {option}: expected a finite number")
          for option, value in (("--speed", "inf"), ("--lag", "nan"), ("--battery", "2"), ("--drain", "-1"))],
        (["mavlink-emulator", "--port", "-1"], "--port must be 0..65535"),
        (["bench", "sim", "--missions", "0"], "--missions must be at least 1"),
    ],
    "names with dots and ..": [
        (["map", "info", "{d}/..txt"], "a map name is used in file names and cannot start with '.'"),
        (["map", "info", "{d}/escape.yaml"], "key 'name': a map name is used in file names and cannot hold '/'"),
        (["mission", "--map", "{d}/hidden.yaml"], "cannot start with '.'"),
        (["train", "--map", "{d}/..txt", "--out", "{d}/run_dots", "--steps", "1"], "cannot start with '.'"),
        (["mission", "--plot", "{d}/../no_such_folder/x.png"], "no_such_folder does not exist"),
        (["mission", "--plot", "/nonexistent/x.png"], "--plot /nonexistent/x.png: cannot write: folder /nonexistent"),
        (["mission", "--plot", "{d}/city.v2.txt"], "give a .png, .pdf or .svg file"),
        (["replay", "{bag}", "--plot", "{d}/../no_such_folder/x.png"], "no_such_folder does not exist"),
        (["evaluate", "--map", "manhattan32", "--sweep", "uavs", "--plot", "/nonexistent/x.png"],
         "cannot write: folder /nonexistent does not exist"),
        (["map", "render", "{d}/city.v2.txt", "{d}/../no_such_folder/x.png"], "no_such_folder does not exist"),
    ],
}
PROBES = [(door, argv, expected) for door, probes in DOORS.items() for argv, expected in probes]


def tree_hashes(*roots: Path) -> dict[str, str]:
    """sha256 of every file under ``roots`` (and the roots' own listing), to see that nothing changed."""
    hashes = {}
    for root in roots:
        for path in sorted(root.rglob("*")) if root.is_dir() else [root]:
            if path.is_file():
                hashes[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
            elif path.is_dir():
                hashes[str(path)] = "dir:" + ",".join(sorted(p.name for p in path.iterdir()))
    return hashes


@pytest.fixture()
def no_node_starts(monkeypatch):
    """A probe that got past the input checks would start node processes: fail it instead."""
    from uav_harvest.ros.processes import ProcessGroup

    def tripwire(self, executable, **kwargs):
        raise AssertionError(f"a probe of bad input reached the launcher ({executable})")

    monkeypatch.setattr(ProcessGroup, "start", tripwire)


@pytest.mark.parametrize("door, argv, expected", PROBES,
                         ids=[f"{door}: {' '.join(argv[:4])}"[:90] for door, argv, _ in PROBES])
def test_a_bad_input_is_one_line_exit_code_2_and_changes_nothing(inputs, no_node_starts, capsys, monkeypatch,
                                                                 tmp_path, door, argv, expected):
    monkeypatch.chdir(tmp_path)  # a command that writes beside the working directory writes here
    bag = sample_bag()
    watched = (inputs, bag, REPO / "maps", REPO / "uav_harvest" / "policy" / "shipped")
    before = tree_hashes(*watched)
    argv = [a.replace("{d}", str(inputs)).replace("{bag}", str(bag)) for a in argv]
    code, _, err = run_cli(capsys, *argv)
    lines = error_lines(err)
    expected = expected.replace("{d}", str(inputs))
    errors = [line for line in lines if "error:" in line]
    assert code == 2, lines
    assert not any("Traceback" in line for line in lines), lines
    assert len(errors) == 1 and errors[0] == lines[-1] and expected in errors[0], lines
    assert tree_hashes(*watched) == before  # no input changed, no file or folder appeared among them
    assert not list(tmp_path.iterdir())  # and none in the working directory


def test_every_door_has_probes():
    assert set(DOORS) == {"maps", "scenario arguments", "policy files", "bags", "telemetry URLs", "params files",
                          "recipes", "numbers", "names with dots and .."}
    assert all(len(probes) >= 4 for probes in DOORS.values())


def test_the_console_script_prints_an_argparse_error_in_one_line():
    """The real entry point (argparse's usage error included) in a process of its own."""
    import subprocess
    import sys

    result = subprocess.run([sys.executable, "-m", "uav_harvest.cli", "mission", "--timeout", "nan"],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and result.stdout == ""
    assert result.stderr.splitlines() == [
        "uav-harvest mission: error: argument --timeout: expected a finite number > 0, got nan "
        "(see uav-harvest mission --help)"]


def test_a_failed_train_from_bags_leaves_no_out_folder(inputs, capsys, tmp_path):
    out = tmp_path / "never"
    code, _, err = run_cli(capsys, "train", "--map", "manhattan32", "--out", str(out), "--steps", "0",
                           "--from-bags", str(inputs / "badmeta"))
    lines = error_lines(err)
    assert code == 2 and len(lines) == 1 and not out.exists(), lines


def test_the_default_plot_keeps_a_dotted_mission_id_whole():
    from uav_harvest.commands.mission import default_plot_path

    first, second = Path("bags/city.v2-5-0a1b2c3d"), Path("bags/city.v2-6-4e5f6a7b")
    assert default_plot_path(first) == Path("bags/city.v2-5-0a1b2c3d.png")
    assert default_plot_path(first) != default_plot_path(second)


def test_a_bag_name_is_never_dots_or_hidden():
    from uav_harvest.bags.destination import safe_bag_name

    assert [safe_bag_name(name) for name in ("..", ".", "../x", ".hidden-1-ab", "city.v2-5-ab")] == [
        "mission", "mission", "_x", "hidden-1-ab", "city.v2-5-ab"]
