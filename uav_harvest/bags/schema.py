"""Full ros2msg schema texts (the message plus every nested definition), as rosbag2 writes them.

An MCAP channel with ``ros2msg`` encoding carries the message's own ``.msg`` text followed by one
``MSG: pkg/Type`` section per nested type, separated by lines of ``=``. The texts come from the
installed interface packages (``<prefix>/share/<pkg>/msg/<Type>.msg``), so a bag always describes
exactly the messages the code publishes.

A recorded type is compared with the installed one by its RIHS01 type description hash (what
rosbag2 stores per topic, computed with rosbags from the recorded text), not by the text: other
writers spell the same definition differently (``rosbags-convert``: ``uav_harvest_msgs/Scenario``
for ``Scenario``, no comments). :func:`schema_difference` says what differs when the hashes do not match.
"""
from __future__ import annotations

import json
import os
import re
import sys
from functools import cache
from pathlib import Path
from typing import Any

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


def _parse(type_name: str, text: str, encoding: str = "ros2msg") -> dict[str, Any]:
    """``{pkg/msg/Type: (constants, fields)}`` of a full definition (ros2msg, or ros2idl as rosbag2 writes it)."""
    from rosbags.typesys import get_types_from_idl, get_types_from_msg  # deferred: rosbags

    if encoding != "ros2idl":
        return dict(get_types_from_msg(text, type_name))
    separator = _SEPARATOR + "\n"
    parts = text.split(separator)[1:] if text.startswith(separator + "IDL: ") else [text]
    types: dict[str, Any] = {}
    for part in parts:
        types.update(get_types_from_idl(part.split("\n", 1)[1] if part.startswith("IDL: ") else part))
    return types


def _rihs01(type_name: str, types: dict[str, Any]) -> str:
    """The RIHS01 type description hash of ``type_name`` among the parsed ``types`` (KeyError: one is missing)."""
    from rosbags.typesys import Stores, get_typestore  # deferred: rosbags

    store = get_typestore(Stores.EMPTY)
    store.register(types)
    return store.hash_rihs01(type_name)


def _full_name(type_name: str) -> str:
    package, _, name = type_name.replace("/msg/", "/").partition("/")
    return f"{package}/msg/{name}"


def definition_hash(type_name: str, text: str, encoding: str = "ros2msg") -> str:
    """The RIHS01 hash of a recorded full definition of ``type_name`` (what rosbag2 stores per topic).

    Only the structure counts (field names, types, bounds, nested types), not how a nested type is
    spelled (``Scenario`` or ``uav_harvest_msgs/Scenario``), comments, constants or whitespace.
    Raises ValueError when the text does not define the type.
    """
    type_name = _full_name(type_name)
    try:
        return _rihs01(type_name, _parse(type_name, text, encoding))
    except KeyError as error:
        raise ValueError(f"the definition of {type_name} lacks the nested type {error.args[0]}") from None
    except Exception as error:  # rosbags' parser raises its own types for text it cannot parse
        detail = " ".join(str(error).split())
        detail = detail if len(detail) <= 100 else detail[:97] + "..."
        raise ValueError(f"the definition of {type_name} cannot be parsed ({type(error).__name__}: {detail})") from None


@cache
def installed_hash(type_name: str) -> str:
    """The RIHS01 hash of the installed ``pkg/msg/Type``: the interface package's ``.json``, else computed.

    FileNotFoundError when the type is not installed.
    """
    return type_hash(type_name) or definition_hash(type_name, full_definition(type_name))


def _spell(desc: Any) -> str:
    """A rosbags field description as a ``.msg`` type (``int32[<=4]``, ``uav_harvest_msgs/msg/Scenario``)."""
    kind, detail = int(desc[0]), desc[1]
    if kind == 1:  # BASE: (name, string bound)
        return f"{detail[0]}<={detail[1]}" if detail[1] else str(detail[0])
    if kind == 2:  # NAME
        return str(detail)
    inner, count = detail
    if kind == 3:  # ARRAY
        return f"{_spell(inner)}[{count}]"
    return f"{_spell(inner)}[<={count}]" if count else f"{_spell(inner)}[]"


def _nested(fields: list) -> list[str]:
    names = []
    for _, desc in fields:
        while int(desc[0]) in (3, 4):
            desc = desc[1][0]
        if int(desc[0]) == 2:
            names.append(str(desc[1]))
    return names


def _field_difference(name: str, mine: list, theirs: list) -> str | None:
    if [(f, _spell(d)) for f, d in mine] == [(f, _spell(d)) for f, d in theirs]:
        return None
    mine_names, their_names = [f for f, _ in mine], [f for f, _ in theirs]
    lacks = [f for f in mine_names if f not in their_names]
    extra = [f for f in their_names if f not in mine_names]
    parts = []
    if lacks:
        parts.append(f"the bag lacks {', '.join(lacks)}")
    if extra:
        parts.append(f"the bag has {', '.join(extra)} that the installed one has not")
    if not parts:
        installed, recorded = dict(mine), dict(theirs)
        changed = [f"{f} ({_spell(recorded[f])} in the bag, {_spell(installed[f])} installed)"
                   for f in mine_names if _spell(recorded[f]) != _spell(installed[f])]
        parts.append(f"field types differ: {', '.join(changed)}" if changed else "the field order differs")
    return f"{name}: " + "; ".join(parts)


def schema_difference(type_name: str, recorded: str, encoding: str = "ros2msg") -> str | None:
    """None if the recorded definition of ``type_name`` hashes to the installed type's RIHS01, else what differs.

    Types are matched by their RIHS01 type description hashes (:func:`definition_hash`), so a bag
    that another tool rewrote (``rosbags-convert`` spells nested types ``pkg/Type`` and drops the
    comments) is accepted while a changed field is not. The answer names the (nested) type and the
    fields that differ. FileNotFoundError when ``type_name`` is not installed.
    """
    type_name = _full_name(type_name)
    installed = installed_hash(type_name)
    try:
        if definition_hash(type_name, recorded, encoding) == installed:
            return None
        theirs = _parse(type_name, recorded, encoding)
    except ValueError as error:
        return f"{error}"
    mine = _parse(type_name, full_definition(type_name))
    pending, seen = [type_name], {type_name}
    while pending:  # the root first, then its nested types in the order they are used
        name = pending.pop(0)
        if name not in theirs:
            return f"{type_name}: the bag's definition lacks the nested type {name}"
        difference = _field_difference(name, mine[name][1], theirs[name][1])
        if difference:
            return difference
        for nested in _nested(mine[name][1]):
            if nested not in seen:
                seen.add(nested)
                pending.append(nested)
    return f"{type_name}: its type description hash differs ({installed} installed)"
