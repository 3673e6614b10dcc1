"""Writing and reading rosbag2 bags (MCAP storage) without rosbag2 and without rclpy.

:class:`BagWriter` is the one writer of the project: the ``recorder`` node and ``selftrig record``
feed it raw CDR bytes, tests feed it serialized messages. Every connection carries the message
definition of the ROS 2 Jazzy typestore, so independent readers (``mcap`` + ``mcap_ros2``) can
decode the bag without any ROS install. :func:`read_bag` is that independent reader.
"""

from __future__ import annotations

import contextlib
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Iterator

from selftrig_ros.core.errors import BagFileError, InvalidInputError

#: rosbag2 metadata version written (Jazzy's rosbag2 writes 9).
BAG_VERSION: Final = 9


def _jazzy_typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def is_storable_type(type_name: str) -> bool:
    """True when the ROS 2 Jazzy typestore knows ``type_name``, so its definition can be stored."""
    return type_name in _jazzy_typestore().fielddefs


@dataclass
class TopicStats:
    """Counters of one recorded topic: messages and payload bytes written so far."""

    type_name: str
    messages: int = 0
    payload_bytes: int = 0


class BagWriter:
    """Append raw CDR messages to a new rosbag2 bag (MCAP storage, metadata version 9).

    Use as a context manager or call :meth:`close` in a ``finally``: without it the MCAP footer
    and ``metadata.yaml`` are missing. Not thread-safe: call from one thread (the executor's).

    Parameters
    ----------
    path : directory of the bag to create; must not exist (its parent is created if needed).

    Raises
    ------
    BagFileError
        When ``path`` exists (file or directory), naming it.
    """

    def __init__(self, path: Path | str) -> None:
        # rosbags is imported here so that importing this module stays cheap for readers.
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagFileError(f"bag path {str(self.path)!r} already exists; refusing to overwrite it")
        self._typestore = _jazzy_typestore()
        self._writer = Writer(self.path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, Any] = {}
        self.stats: dict[str, TopicStats] = {}
        self._closed = False

    def add_topic(self, topic: str, type_name: str) -> None:
        """Register ``topic`` with message type ``type_name`` (e.g. ``'geometry_msgs/msg/PoseStamped'``).

        Raises
        ------
        InvalidInputError
            When the topic is registered already or the type is unknown to the Jazzy typestore.
        """
        if topic in self._connections:
            raise InvalidInputError(f"topic {topic!r} is registered in the bag already")
        if not is_storable_type(type_name):
            raise InvalidInputError(f"message type {type_name!r} of topic {topic!r} is unknown to the "
                                    "ROS 2 Jazzy typestore, so its definition cannot be stored")
        self._connections[topic] = self._writer.add_connection(topic, type_name, typestore=self._typestore)
        self.stats[topic] = TopicStats(type_name)

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message of ``topic`` with log time ``log_time_ns`` [ns]."""
        self._writer.write(self._connections[topic], log_time_ns, data)
        stats = self.stats[topic]
        stats.messages += 1
        stats.payload_bytes += len(data)

    def serialize(self, message: Any, type_name: str) -> bytes:
        """CDR bytes of a rosbags message object (used to write synthetic bags in tests and tools)."""
        return bytes(self._typestore.serialize_cdr(message, type_name))

    def message_types(self) -> Any:
        """The typestore's message classes (``types['geometry_msgs/msg/PoseStamped'](...)``)."""
        return self._typestore.types

    def close(self) -> None:
        """Write the MCAP footer and ``metadata.yaml``; further calls do nothing."""
        if not self._closed:
            self._closed = True
            self._writer.close()

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


@dataclass(frozen=True)
class BagMessage:
    """One decoded message: topic, log time [ns], type name, and the decoded object."""

    topic: str
    log_time_ns: int
    type_name: str
    message: Any


def mcap_file(bag: Path | str) -> Path:
    """The single ``.mcap`` file of a bag directory (or ``bag`` itself if it is a file).

    Raises
    ------
    BagFileError
        When the path does not exist or the directory holds no or several ``.mcap`` files.
    """
    bag = Path(bag)
    if bag.is_file():
        return bag
    if not bag.is_dir():
        raise BagFileError(f"bag {str(bag)!r} does not exist")
    files = sorted(bag.glob("*.mcap"))
    if len(files) != 1:
        raise BagFileError(f"bag {str(bag)!r} must hold exactly one .mcap file, found {len(files)}")
    return files[0]


@contextlib.contextmanager
def _readable(path: Path) -> Iterator[None]:
    """Turn the MCAP reader's errors on a damaged file into one BagFileError naming the file."""
    from mcap.exceptions import McapError

    try:
        yield
    except (McapError, struct.error, EOFError) as exc:
        raise BagFileError(f"{str(path)!r} is not a readable MCAP file ({type(exc).__name__}: {exc})") from exc


def read_bag(bag: Path | str, topics: list[str] | None = None) -> Iterator[BagMessage]:
    """Decode the messages of a bag in log-time order with the independent MCAP reader.

    Parameters
    ----------
    bag : bag directory (as written by :class:`BagWriter` or rosbag2) or ``.mcap`` file.
    topics : bag topic names to read (exactly as stored, e.g. ``'/robot/pose'``); None for all.

    Raises
    ------
    BagFileError
        When the bag is missing or its MCAP file is damaged (not MCAP, truncated record).
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = mcap_file(bag)
    with path.open("rb") as stream, _readable(path):
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield BagMessage(channel.topic, message.log_time, schema.name if schema is not None else "", decoded)


def bag_topics(bag: Path | str) -> dict[str, str]:
    """Topic name -> message type name of every channel in the bag."""
    from mcap.reader import make_reader

    path = mcap_file(bag)
    with path.open("rb") as stream, _readable(path):
        summary = make_reader(stream).get_summary()
    if summary is None:
        raise BagFileError(f"bag {str(bag)!r} has no MCAP summary (was the recording closed cleanly?)")
    return {channel.topic: summary.schemas[channel.schema_id].name for channel in summary.channels.values()}
