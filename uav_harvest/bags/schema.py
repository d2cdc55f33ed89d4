"""Full ros2msg schema texts (the message plus every nested definition), as rosbag2 writes them.

An MCAP channel with ``ros2msg`` encoding carries the message's own ``.msg`` text followed by one
``MSG: pkg/Type`` section per nested type, separated by lines of ``=``. The texts come from the
installed interface packages (``<prefix>/share/<pkg>/msg/<Type>.msg``), so a bag always describes
exactly the messages the code publishes.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path

PRIMITIVES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring",
}
_SEPARATOR = "=" * 80
_FIELD = re.compile(r"^\s*([A-Za-z0-9_/]+)(?:<=\d+)?(?:\[[^\]]*\])?\s+[A-Za-z0-9_]+(?:\s|$)")


def _share_roots() -> list[Path]:
    roots = [Path(p) / "share" for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    roots.append(Path(sys.prefix) / "share")
    return roots


@cache
def msg_text(type_name: str) -> str:
    """The ``.msg`` text of ``pkg/Type`` or ``pkg/msg/Type``."""
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    for root in _share_roots():
        path = root / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
    raise FileNotFoundError(f"no definition of {type_name} under {[str(r) for r in _share_roots()]}")


def _nested_types(package: str, text: str) -> list[str]:
    nested = []
    for line in text.splitlines():
        line = line.split("#", 1)[0]
        match = _FIELD.match(line)
        if not match or "=" in line.split()[1]:  # constants are not fields
            continue
        field_type = match.group(1)
        if field_type in PRIMITIVES:
            continue
        if field_type == "Header":
            field_type = "std_msgs/Header"
        elif "/" not in field_type:
            field_type = f"{package}/{field_type}"
        nested.append(field_type)
    return nested


@cache
def full_definition(type_name: str) -> str:
    """The message definition with all nested types appended (depth-first, each once)."""
    type_name = type_name.replace("/msg/", "/")
    root_text = msg_text(type_name)
    sections: list[str] = []
    seen: set[str] = set()

    def visit(name: str) -> None:
        for nested in _nested_types(name.partition("/")[0], msg_text(name)):
            if nested in seen:
                continue
            seen.add(nested)
            sections.append(f"{_SEPARATOR}\nMSG: {nested}\n{msg_text(nested)}")
            visit(nested)

    visit(type_name)
    return "\n".join([root_text.rstrip("\n"), *sections]) + "\n"


def ros_type_name(message_class: type) -> str:
    """``uav_harvest_msgs/msg/WorldState`` for a generated message class."""
    module = message_class.__module__.split(".")
    return f"{module[0]}/msg/{message_class.__name__}"


@cache
def type_hash(type_name: str) -> str:
    """The ``RIHS01_...`` type description hash of ``pkg/msg/Type`` from the installed ``.json``, or ``""``.

    rosbag2 (Jazzy) stores it per topic (``type_description_hash``); an empty string is what it
    writes when the hash is unknown, so a missing file is not an error.
    """

    package, _, name = type_name.replace("/msg/", "/").partition("/")
    full_name = f"{package}/msg/{name}"
    for root in _share_roots():
        path = root / package / "msg" / f"{name}.json"
        if path.is_file():
            try:
                hashes = json.loads(path.read_text()).get("type_hashes", [])
            except (OSError, ValueError):
                return ""
            for entry in hashes:
                if entry.get("type_name") == full_name:
                    return str(entry.get("hash_string", ""))
            return ""
    return ""


def is_installed(type_name: str) -> bool:
    """Whether the ``.msg`` definition of ``type_name`` is installed (so it can be published)."""
    try:
        msg_text(type_name)
    except FileNotFoundError:
        return False
    return True


def definition_sections(text: str) -> dict[str, list[str]]:
    """A full ros2msg definition split into ``{type: [normalized field/constant lines]}`` (root type: ``""``)."""
    sections: dict[str, list[str]] = {"": []}
    current = ""
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line or set(line) == {"="}:
            continue
        if line.startswith("MSG:"):
            current = line[4:].strip().replace("/msg/", "/")
            sections.setdefault(current, [])
            continue
        sections[current].append(" ".join(line.split()))
    return sections


def _field_names(lines: list[str]) -> list[str]:
    return [line.split()[1].split("=")[0] for line in lines if len(line.split()) >= 2]


def schema_difference(type_name: str, recorded: str) -> str | None:
    """None if the recorded schema text of ``type_name`` defines the installed message, else what differs."""
    installed = definition_sections(full_definition(type_name))
    bag = definition_sections(recorded)
    for section in [""] + sorted(set(installed) | set(bag) - {""}):
        if section not in bag or section not in installed:
            continue
        mine, theirs = installed[section], bag[section]
        if mine == theirs:
            continue
        name = section or type_name.replace("/msg/", "/")
        added = [f for f in _field_names(mine) if f not in _field_names(theirs)]
        removed = [f for f in _field_names(theirs) if f not in _field_names(mine)]
        parts = []
        if added:
            parts.append(f"the bag lacks {', '.join(added)}")
        if removed:
            parts.append(f"the bag has {', '.join(removed)} that the installed one has not")
        return f"{name}: " + ("; ".join(parts) if parts else "field types or order differ")
    missing = sorted(set(installed) - set(bag))
    if missing:
        return f"{type_name}: the bag's definition lacks the nested type(s) {', '.join(missing)}"
    return None
