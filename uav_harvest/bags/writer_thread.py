"""The recorder's writer thread: a bag written off the executor's thread, fed by a bounded queue.

The recorder's subscription callbacks only read what they must from a message's bytes (its stamp and
mission) and put a :class:`QueuedMessage` on the queue; this thread takes the items in order and does
the work: it opens each mission's bag (:class:`OpenBag`), registers topics and writes the messages
(:class:`~uav_harvest.bags.mcap_writer.Rosbag2BagWriter`), draws a viewer frame after each world state
(the ``frames`` hook of the bag, which the node gives), flushes (``FLUSH``, the node's
``flush_period_s`` timer) and closes the bag (:class:`CloseBag`). One queue, one consumer: the bag's
content and order, log times included, are those of writing in the callbacks. In a composed graph
(every node on one executor thread) the step then no longer waits for the recorder's MCAP writes,
frames and flushes.

The thread writes in batches (:data:`COALESCE_S`): Python runs one thread at a time (the GIL), and
handing it over for every message cost the step more than the writes did. The queue is bounded
(``max_queued`` items): a writer that falls that far behind makes the callbacks
wait for room, so nothing is lost (the graph slows down instead). :meth:`BagWriterThread.stop` drains the
queue and closes the open bag (the node's shutdown, on SIGINT/SIGTERM too); a process killed with
SIGKILL loses what still waited in the queue besides the unflushed chunk. A write that fails (disk full,
device gone: ``OSError``) ends that bag as it is (``uav-harvest bag repair`` recovers it) and the thread
goes on with the next one; what comes for the abandoned bag is counted as dropped. No rclpy here: the
node passes its logger's functions and the frame hook.
"""
from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from uav_harvest.bags.mcap_writer import Rosbag2BagWriter, WriteStatistics
from uav_harvest.ros import topics
from uav_harvest.ros.topics import TopicSpec

#: Items the queue holds before a callback waits for room (a few seconds of a busy graph).
MAX_QUEUED = 10_000
#: How long :meth:`BagWriterThread.stop` waits for the queue to drain.
DRAIN_TIMEOUT_S = 30.0
#: Once an item arrives the thread waits this long before it writes what has come: a lockstep step's
#: messages arrive within it and are written in one go, so the thread takes the GIL from the executor's
#: thread once a step rather than once a message (each hand-over can cost that thread up to Python's
#: 5 ms switch interval on a loaded machine).
COALESCE_S = 0.002


@dataclass(frozen=True)
class QueuedMessage:
    """One received message: its topic and spec, the CDR bytes DDS delivered, its log time and its mission
    (None: a type without ``mission_id``)."""

    topic: str
    spec: TopicSpec
    data: bytes
    log_time_ns: int
    mission_id: str | None = None


#: viewer frames: the frame drawn from a world state's bytes at its log time (runs on the writer thread).
FrameHook = Callable[[bytes, int], QueuedMessage]


@dataclass(frozen=True)
class OpenBag:
    """Open the bag of mission ``mission_id`` in ``directory`` (and close the one still open)."""

    mission_id: str
    directory: Path
    custom_data: dict[str, str]
    metadata_name: str  # the MCAP metadata record that holds custom_data too
    chunk_size: int
    fsync: bool
    frames: FrameHook | None = None  # viewer_frames: a frame after every world state
    first: tuple[QueuedMessage, ...] = field(default_factory=tuple)  # written first (the markers' delete-all)


@dataclass(frozen=True)
class CloseBag:
    """Close the open bag; ``left_out``: messages of other missions kept out of it (said in the last line)."""

    left_out: int = 0


#: Queue items without data: flush the open bag; end the thread.
FLUSH = object()
_STOP = object()


class BagWriterThread:
    """The thread that writes the recorder's bags (module doc); the methods put items on its queue."""

    def __init__(self, info: Callable[[str], object], error: Callable[[str], object],
                 max_queued: int = MAX_QUEUED) -> None:
        self._info, self._error = info, error
        self._queue: queue.Queue = queue.Queue(maxsize=max_queued)
        self._writer: Rosbag2BagWriter | None = None
        self._bag: OpenBag | None = None
        #: Messages of the current bag not written (it was abandoned, or could not be opened).
        self.dropped = 0
        #: Why the current bag was abandoned or not opened ("" if it was not).
        self.failure = ""
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    # --- the node's side (executor thread) ---------------------------------------------------------

    def open(self, bag: OpenBag) -> None:
        self._queue.put(bag)

    def write(self, message: QueuedMessage) -> None:
        self._queue.put(message)

    def flush(self) -> None:
        self._queue.put(FLUSH)

    def close(self, left_out: int = 0) -> None:
        self._queue.put(CloseBag(left_out))

    @property
    def stats(self) -> WriteStatistics | None:
        """The open bag's counts (None: no bag open); read while the thread writes, for diagnostics."""
        writer = self._writer
        return None if writer is None else writer.stats

    @property
    def queued(self) -> int:
        return self._queue.qsize()

    def stop(self, timeout_s: float = DRAIN_TIMEOUT_S) -> bool:
        """Close the open bag, write everything queued and end the thread; False if that took over ``timeout_s``."""
        if not self._thread.is_alive():
            return True
        try:
            self._queue.put(CloseBag(), timeout=timeout_s)
            self._queue.put(_STOP, timeout=timeout_s)
        except queue.Full:
            return False
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    # --- the writer thread ---------------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            batch = [self._queue.get()]
            time.sleep(COALESCE_S)  # the rest of the step's messages come meanwhile: one GIL hand-over a batch
            while not self._queue.empty():
                batch.append(self._queue.get_nowait())  # (only this thread takes from the queue)
            for item in batch:
                if item is _STOP:
                    return
                try:
                    self._handle(item)
                except OSError as error:
                    self._give_up(error)
                except Exception as error:  # noqa: BLE001 - a bug must not stop the thread (the callbacks would wait)
                    self._give_up(OSError(f"{type(error).__name__}: {error}"))

    def _handle(self, item: QueuedMessage | OpenBag | CloseBag | object) -> None:
        if isinstance(item, QueuedMessage):
            self._write(item)
        elif item is FLUSH:
            if self._writer is not None:
                self._writer.flush()
        elif isinstance(item, OpenBag):
            self._close(CloseBag())
            self._open(item)
        elif isinstance(item, CloseBag):
            self._close(item)

    def _write(self, message: QueuedMessage) -> None:
        writer = self._writer
        if writer is None:
            self.dropped += 1
            return
        if message.topic not in writer.topics:
            writer.add_topic(message.topic, message.spec.type_name, message.spec.qos_spec.rosbag2_yaml())
        writer.write_serialized(message.topic, message.data, log_time_ns=message.log_time_ns)
        if message.spec is topics.WORLD_STATE and self._bag is not None and self._bag.frames is not None:
            self._write(self._bag.frames(message.data, message.log_time_ns))

    def _open(self, bag: OpenBag) -> None:
        self._bag, self.dropped, self.failure = bag, 0, ""
        writer = None
        try:
            writer = Rosbag2BagWriter(bag.directory, custom_data=bag.custom_data, chunk_size=bag.chunk_size,
                                      fsync=bag.fsync)
            writer.add_metadata(bag.metadata_name, bag.custom_data)
        except (OSError, ValueError) as error:
            self._error(f"cannot record mission {bag.mission_id} to {bag.directory}: {error}")
            self.failure = f"mission {bag.mission_id} not recorded: {error}"
            if writer is not None:
                writer.abandon()
            return
        self._writer = writer
        for message in bag.first:
            self._write(message)
        self._info(f"recording mission {bag.mission_id} to {bag.directory}")

    def _close(self, close: CloseBag) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        written = writer.stats.written
        try:
            writer.close()
        except OSError:
            self._writer = writer  # _give_up abandons it
            raise
        left_out = f"; {close.left_out} messages of other missions left out" if close.left_out else ""
        self._info(f"bag {writer.directory} closed: {written} messages{left_out}")

    def _give_up(self, error: OSError) -> None:
        """A write failed (disk full, device gone): end this bag as it is; repair recovers it."""
        path = None if self._bag is None else self._bag.directory
        self._error(f"cannot write bag {path}: {error.strerror or error}; this mission's recording stops here "
                    f"(`uav-harvest bag repair {path}` recovers it)")
        if self._writer is not None:
            self._writer.abandon()
        self._writer = None
        self.failure = f"bag {path} abandoned: {error.strerror or error}"
