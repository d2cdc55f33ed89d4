"""Damaged bags through every command that reads one: nothing crashes and no CRC-valid message is lost.

The sample mission bag is mutated the ways disks, transfers and killed recorders damage files: cut off
at a random byte, bytes flipped inside a random chunk (its compressed data, its header or its length
field), bytes flipped in the footer and in the summary, and a metadata.yaml that is garbage, cut
off, not a mapping or not UTF-8. For each mutant ``bag info``, ``replay --resim`` and ``bag repair``
(run in-process through the CLI's ``main``) must end in a documented exit code with no traceback and
at most one error line, leave the mutant as it was, and the repaired bag must hold every message of
every chunk the mutation left intact, as the mcap library's own reader reads the repaired file.
"""
from __future__ import annotations

import hashlib
import json
import random
import shutil
from collections import Counter
from pathlib import Path

import pytest
from support.bags import sample_bag
from support.cli import error_lines, run_cli

SEED = 36
CUTS = 10
CHUNK_FLIPS = 14


def original_chunks(file: Path) -> list[tuple[int, int, Counter]]:
    """(start, length, messages as a multiset of (topic, log time, data)) of each chunk, read by the mcap library."""
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import breakup_chunk

    with open(file, "rb") as stream:
        summary = make_reader(stream).get_summary()
        topics = {channel.id: channel.topic for channel in summary.channels.values()}
        chunks = []
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            stream.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(stream))
            messages = Counter((topics[r.channel_id], r.log_time, r.data)
                               for r in breakup_chunk(chunk, validate_crc=True) if isinstance(r, Message))
            chunks.append((index.chunk_start_offset, index.chunk_length, messages))
    return chunks


def schemas_of(file: Path) -> dict[str, bytes]:
    """name -> definition text of every schema of a complete MCAP file (the mcap library's reader)."""
    from mcap.reader import make_reader

    with open(file, "rb") as stream:
        return {schema.name: schema.data for schema in make_reader(stream).get_summary().schemas.values()}


def record_offsets(file: Path, start: int, end: int) -> list[tuple[int, int, int]]:
    """(offset, opcode, length) of the records from ``start`` to ``end`` (outside chunks)."""
    import struct

    data, records, position = file.read_bytes(), [], start
    while position < end:
        opcode, length = data[position], struct.unpack_from("<Q", data, position + 1)[0]
        records.append((position, opcode, length))
        position += 9 + length
    return records


def messages_of(file: Path) -> Counter:
    """Every message of a complete MCAP file, through its summary and indexes (the mcap library's reader)."""
    from mcap.reader import make_reader

    with open(file, "rb") as stream:
        return Counter((channel.topic, message.log_time, message.data)
                       for _, channel, message in make_reader(stream).iter_messages())


def mutants() -> list[tuple[str, str, object]]:
    """(id, kind, argument) of every mutation, from a fixed seed."""
    rng = random.Random(SEED)
    [file] = sample_bag().glob("*.mcap")
    size = file.stat().st_size
    chunks = original_chunks(file)
    cases: list[tuple[str, str, object]] = []
    for _ in range(CUTS):
        cut = rng.randrange(9, size - 1)
        cases.append((f"cut at {cut}", "cut", cut))
    for _ in range(CHUNK_FLIPS):
        k = rng.randrange(len(chunks))
        start, length, _ = chunks[k]
        where = rng.choice(["data", "data", "header", "length", "opcode"])
        offset = {"data": start + rng.randrange(40, length), "header": start + 9 + rng.randrange(0, 28),
                  "length": start + 1 + rng.randrange(0, 4), "opcode": start}[where]
        count = rng.randint(1, 8)
        cases.append((f"flip {count} in chunk {k} {where} at {offset}", "flip", (offset, count)))
    summary_start = chunks[-1][0] + chunks[-1][1]
    for offset in (size - 8 - 29, size - 8 - 20, size - 8 - 12, size - 8 - 4, size - 8 - 1, size - 3):
        cases.append((f"flip footer byte {offset}", "flip", (offset, 1)))
    for _ in range(3):
        offset = rng.randrange(summary_start, size - 8 - 29)
        cases.append((f"flip summary byte {offset}", "flip", (offset, 2)))
    # No CRC covers one record of the summary or the header: a flipped byte in the summary's copy of a schema
    # must not replace the chunk's (CRC-checked) one; a damaged header must not hide the intact chunks.
    import struct

    data = file.read_bytes()
    summary_at = struct.unpack_from("<Q", data, size - 8 - 20)[0]
    schemas = [(o, n) for o, op, n in record_offsets(file, summary_at, size - 8 - 29) if op == 0x03]
    cases.append(("flip the summary's first schema text", "flip", (schemas[0][0] + 9 + schemas[0][1] - 20, 1)))
    cases.append(("flip the header's profile", "flip", (8 + 9 + 4, 2)))
    for name, text in (("garbage", bytes(rng.randrange(256) for _ in range(300))),
                       ("cut yaml", b"rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: [mc"),
                       ("not a mapping", b"- 1\n- 2\n"), ("latin-1", "name: \xe9\n".encode("latin-1"))):
        cases.append((f"metadata.yaml {name}", "metadata", text))
    return cases


MUTANTS = mutants()


def apply(bag: Path, kind: str, argument) -> None:
    [file] = bag.glob("*.mcap")
    data = bytearray(file.read_bytes())
    if kind == "cut":
        data = data[:argument]
    elif kind == "flip":
        offset, count = argument
        for position in range(offset, min(offset + count, len(data))):
            data[position] ^= 0xA5
    else:
        (bag / "metadata.yaml").write_bytes(argument)
        return
    file.write_bytes(bytes(data))


def untouched(chunks, kind: str, argument) -> Counter:
    """The messages of the chunks the mutation left byte for byte as they were."""
    if kind == "metadata":
        return sum((messages for _, _, messages in chunks), Counter())
    if kind == "cut":
        spans = [(argument, 1 << 62)]
    else:
        offset, count = argument
        spans = [(offset, offset + count)]
    kept: Counter = Counter()
    for start, length, messages in chunks:
        if all(end <= start or begin >= start + length for begin, end in spans):
            kept |= messages
    return kept


def tree_hash(path: Path) -> str:
    digest = hashlib.sha256()
    for file in sorted(path.rglob("*")):
        if file.is_file():
            digest.update(file.name.encode() + file.read_bytes())
    return digest.hexdigest()


def assert_clean(code: int, err: list[str], allowed: tuple[int, ...], what: str) -> None:
    assert code in allowed, (what, code, err)
    assert not any("Traceback" in line for line in err), (what, err)
    assert sum("error:" in line for line in err) <= 1, (what, err)
    if code == 2:
        assert err and "error:" in err[-1], (what, err)


@pytest.mark.parametrize("kind, argument", [(kind, argument) for _, kind, argument in MUTANTS],
                         ids=[name for name, _, _ in MUTANTS])
def test_a_damaged_bag_crashes_nothing_and_repair_keeps_every_intact_chunk(tmp_path, capsys, kind, argument):
    [original] = sample_bag().glob("*.mcap")
    chunks = original_chunks(original)
    bag = tmp_path / "bag"
    shutil.copytree(sample_bag(), bag)
    apply(bag, kind, argument)
    before = tree_hash(bag)

    code, out, stderr = run_cli(capsys, "bag", "info", str(bag), "--json")
    err = error_lines(stderr)
    assert_clean(code, err, (0, 2), "bag info")
    if code == 0:
        info = json.loads(out)
        assert info["state"] in ("complete", "truncated", "damaged", "damaged, truncated")
        if kind == "cut":
            assert "truncated" in info["state"]
    code, out, stderr = run_cli(capsys, "replay", str(bag), "--resim", "--json")
    err = error_lines(stderr)
    assert_clean(code, err, (0, 2), "replay --resim")  # never 1: a damaged bag is refused, not re-simulated wrong
    if code == 2:
        assert "bag repair" in err[-1], err  # the refusal says how to recover the bag
    assert tree_hash(bag) == before  # info and replay change nothing

    repaired = tmp_path / "repaired"
    code, out, stderr = run_cli(capsys, "bag", "repair", str(bag), "-o", str(repaired), "--json")
    err = error_lines(stderr)
    assert_clean(code, err, (0, 2, 3), "bag repair")
    assert tree_hash(bag) == before  # the original is left as it was
    must_survive = untouched(chunks, kind, argument)
    if code == 2:
        assert not must_survive, err  # refused only when nothing intact was left to keep
        assert not repaired.exists()
        return
    report = json.loads(out)
    assert (code == 3) == report["lost_data"]
    [file] = repaired.glob("*.mcap")
    recovered = messages_of(file)
    assert must_survive <= recovered, f"lost {(must_survive - recovered).total()} messages of intact chunks"
    assert report["messages"] == recovered.total()
    everything = sum((messages for _, _, messages in chunks), Counter())
    assert recovered <= everything  # nothing made up from damaged bytes
    if report["messages_lost"] is not None:
        assert report["messages_lost"] == (everything - recovered).total()
    original_schemas = schemas_of(original)
    assert {name: original_schemas.get(name) for name in schemas_of(file)} == schemas_of(file)  # none garbled
