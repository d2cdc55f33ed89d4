"""Write ROS 2 messages to an MCAP file (ros2msg schemas, CDR encoding, chunked, zstd)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, BinaryIO

from mcap.writer import CompressionType, Writer

from uav_harvest.bags.schema import full_definition, ros_type_name


class McapBagWriter:
    """A minimal rosbag2-compatible MCAP writer: one channel per topic, messages as rclpy CDR bytes."""

    def __init__(self, path: str | Path, chunk_size: int = 1024 * 1024,
                 compression: CompressionType = CompressionType.ZSTD) -> None:
        self.path = Path(path)
        self._stream: BinaryIO = open(self.path, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression=compression)
        self._writer.start(profile="ros2", library="uav_harvest")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0

    def add_topic(self, topic: str, type_name: str, qos_profiles: str = "") -> int:
        """Register ``topic`` with ROS type ``pkg/msg/Type``; returns the channel id."""
        if topic in self._channels:
            return self._channels[topic]
        type_name = type_name if "/msg/" in type_name else type_name.replace("/", "/msg/", 1)
        if type_name not in self._schemas:
            self._schemas[type_name] = self._writer.register_schema(
                name=type_name, encoding="ros2msg", data=full_definition(type_name).encode())
        metadata = {"offered_qos_profiles": qos_profiles} if qos_profiles else {}
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[type_name], metadata=metadata)
        self._channels[topic] = channel_id
        return channel_id

    def write_serialized(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        self._writer.add_message(channel_id=self._channels[topic], log_time=log_time_ns, data=data,
                                 publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                                 sequence=self._sequence)
        self._sequence += 1

    def write(self, topic: str, message: Any, log_time_ns: int) -> None:
        """Serialize an rclpy message and write it (the topic is registered on first use)."""
        from rclpy.serialization import serialize_message

        if topic not in self._channels:
            self.add_topic(topic, ros_type_name(type(message)))
        self.write_serialized(topic, serialize_message(message), log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """An MCAP metadata record ``name`` with string values (e.g. map, scenario, seeds, versions)."""
        self._writer.add_metadata(name=name, data={str(k): str(v) for k, v in data.items()})

    def close(self) -> None:
        if not self._stream.closed:
            self._writer.finish()
            self._stream.close()

    def __enter__(self) -> "McapBagWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
