"""The learner's replay journal (ROS-free): what a restarted learner reads to say what it lost."""
from __future__ import annotations

from uav_harvest.nodes.learner import JournalRecord, ReplayJournal


def test_the_journal_names_what_came_after_its_checkpoint_and_survives_a_cut_last_line(tmp_path):
    path = tmp_path / "learner_journal.tsv"
    journal = ReplayJournal(path)
    journal.start(20, 20, [("m-1", 18), ("m-1", 19)], last_version=4)
    journal.stored("/sim0", "m-2", 0)
    journal.published(5)
    journal.stored("", "m-2", 1)
    journal.stream.write("stored\t/sim0\tm-2")  # a line cut by the kill
    journal.close()
    record = ReplayJournal.read(path)
    assert record == JournalRecord(updates=20, step=20, checkpointed=[("m-1", 18), ("m-1", 19)],
                                   lost=[("/sim0", "m-2", 0), ("/", "m-2", 1)], last_version=5)
    # The next checkpoint starts it afresh (atomically): nothing is lost after it.
    journal.start(25, 22, [("m-2", 0), ("m-2", 1)], last_version=5)
    journal.close()
    assert ReplayJournal.read(path).lost == [] and ReplayJournal.read(path).updates == 25


def test_a_missing_or_foreign_journal_reads_as_none(tmp_path):
    assert ReplayJournal.read(tmp_path / "missing.tsv") is None
    (tmp_path / "foreign.tsv").write_text("hello\tworld\n")
    assert ReplayJournal.read(tmp_path / "foreign.tsv") is None
    (tmp_path / "binary.tsv").write_bytes(b"\xff\xfe\x00")
    assert ReplayJournal.read(tmp_path / "binary.tsv") is None
