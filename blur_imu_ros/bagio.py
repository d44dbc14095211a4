"""Bag input and output with rosbags: ROS 2 bags (sqlite3, mcap, bare .db3/.mcap files) and ROS 1 bags in,
ROS 2 bags (sqlite3 or mcap) out.

Bags without embedded message definitions are read with the ROS 2 Jazzy typestore (pinned, never
``Stores.LATEST``, so a rosbags upgrade cannot change how old bags decode). Inputs are opened read-only
(sqlite3 with ``immutable=1``, mcap and ROS 1 files with mode ``rb``). Errors are :class:`BagError` with a
message that says what to do; read errors name the message at which they happened. A bag that cannot be
opened is read from the part of it that :mod:`.bag_salvage` recovers.
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Iterator, Sequence
from contextlib import suppress
from dataclasses import dataclass
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import yaml
from rosbags.convert.converter import create_connections_converters
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from .bag_salvage import Salvage, salvage

LOG = logging.getLogger("blur_imu_ros")

TYPESTORE_NAME = Stores.ROS2_JAZZY
EXPOSURE_TIME_KEY = "blur_imu_ros.exposure_time"
"""rosbag2 metadata custom_data key of the exposure time (s) in this project's recordings."""
EXPOSURE_STAMP_KEY = "blur_imu_ros.exposure_stamp"
"""Optional custom_data key: what an image stamp marks (start, middle, end of the exposure)."""
SEQUENCE_FILE = "sequence.yaml"

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)
IMU_TYPES = ("sensor_msgs/msg/Imu",)
TWIST_TYPES = ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/TwistWithCovarianceStamped")
STORAGES = ("sqlite3", "mcap")
_STORAGE_PLUGINS = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
_BAG_FILE_SUFFIXES = (".db3", ".mcap", ".yaml", ".zstd")


class BagError(RuntimeError):
    """A bag that cannot be read or written; the message says what to do."""


class TopicError(BagError):
    """A topic missing from the bag or of the wrong type; the message lists what the bag holds."""


class BagReadError(BagError):
    """Reading failed part-way; ``messages_read`` messages were delivered before the failure."""

    def __init__(self, message: str, messages_read: int) -> None:
        super().__init__(message)
        self.messages_read = messages_read


def jazzy_typestore() -> Any:
    """A fresh ROS 2 Jazzy typestore (the project's pinned message definitions)."""
    return get_typestore(TYPESTORE_NAME)


def bag_kind(path: Path) -> str:
    """'rosbag2 directory', 'mcap file', 'sqlite3 file' or 'ROS 1 bag' (how AnyReader will read ``path``)."""
    if path.is_dir():
        return "rosbag2 directory"
    return {".bag": "ROS 1 bag", ".mcap": "mcap file", ".db3": "sqlite3 file"}.get(path.suffix, "unknown")


def stamp_seconds(msg: Any) -> float:
    """header.stamp of a ROS 1 or ROS 2 message in s."""
    stamp = msg.header.stamp
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


@dataclass(frozen=True)
class BagMessage:
    """One message read from a bag."""

    topic: str
    msgtype: str
    recorded_ns: int  # the bag's recording time (ns), not the header stamp
    connection: Connection
    raw: bytes | memoryview
    index: int  # 0-based position among the messages read in this pass

    def describe(self) -> str:
        return f"message {self.index + 1} (topic {self.topic}, recorded at {self.recorded_ns * 1e-9:.6f} s)"


class InputBag:
    """A bag opened read-only with AnyReader; use as a context manager."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()
        self.kind = bag_kind(self.path)
        if not self.path.exists():
            raise BagError(
                f"input bag {self.path} does not exist; give a rosbag2 directory, a .db3/.mcap file or a "
                "ROS 1 .bag file"
            )
        if self.path.is_dir() and not any(e.suffix in (".db3", ".mcap", ".yaml") for e in self.path.iterdir()):
            raise BagError(
                f"input {self.path} is a directory with no bag in it (no metadata.yaml, .db3 or .mcap "
                "file); give the rosbag2 directory that ros2 bag record wrote"
            )
        if self.kind == "unknown":
            raise BagError(
                f"input {self.path} is not a bag: give a rosbag2 directory, a .db3/.mcap file or a ROS 1 .bag file"
            )
        self.damage: Salvage | None = None
        self._tmp: TemporaryDirectory | None = None
        try:
            self.reader = self._open_reader(self.path)
        except Exception as exc:  # rosbags raises AnyReaderError, FileNotFoundError, apsw and YAML errors
            problem = f"cannot open {self.kind} {self.path}: {_describe(exc)}"
            self._tmp = TemporaryDirectory(prefix="blur_imu_ros_salvage_")
            try:
                self.damage = salvage(self.path, Path(self._tmp.name), _describe(exc))
                self.reader = self._open_reader(self.damage.path)
                if not self.reader.message_count:
                    raise BagError("no complete message before the damage")
            except Exception as salvage_exc:
                self._tmp.cleanup()
                LOG.debug("salvaging %s failed: %s", self.path, _describe(salvage_exc))
                raise BagError(f"{problem}; {_damage_hint(self.path)}") from exc
            if self.damage.reason is None:
                LOG.warning("%s; the messages are intact: reading the storage file directly", problem)
            else:
                LOG.warning(
                    "%s; replaying the %d readable messages before the damage", problem, self.reader.message_count
                )

    @staticmethod
    def _open_reader(path: Path) -> AnyReader:
        reader = AnyReader([path], default_typestore=jazzy_typestore())
        reader.open()
        return reader

    def close(self) -> None:
        if self.reader.stack is not None:
            self.reader.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> InputBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ metadata
    @property
    def is_ros1(self) -> bool:
        return not self.reader.is2

    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time)

    @property
    def end_ns(self) -> int:
        return int(self.reader.end_time)

    def topics(self) -> dict[str, str]:
        """Topic name -> message type (rosbags' ROS 2 style names, also for ROS 1 bags)."""
        return {name: str(info.msgtype) for name, info in sorted(self.reader.topics.items())}

    def topic_listing(self) -> str:
        """A one-line list of the bag's topics with type and message count."""
        infos = sorted(self.reader.topics.items())
        if not infos:
            return "the bag holds no topics"
        return "available: " + ", ".join(f"{name} [{info.msgtype}, {info.msgcount} msgs]" for name, info in infos)

    def connections(self, topic: str, types: Sequence[str], role: str) -> list[Connection]:
        """The connections of ``topic``; TopicError listing the bag's topics when missing or of another type."""
        conns = [c for c in self.reader.connections if c.topic == topic]
        if not conns:
            raise TopicError(f"{role} topic {topic} is not in {self.path}; {self.topic_listing()}")
        wrong = sorted({c.msgtype for c in conns if c.msgtype not in types})
        if wrong:
            raise TopicError(
                f"{role} topic {topic} has type {', '.join(wrong)}, expected {' or '.join(types)}; "
                f"{self.topic_listing()}"
            )
        return conns

    def message_count(self, connections: Sequence[Connection]) -> int:
        return int(sum(c.msgcount for c in connections))

    def custom_data(self) -> dict[str, str]:
        """rosbag2 metadata custom_data (of metadata.yaml, also beside a bare .db3/.mcap file); {} for ROS 1."""
        data: dict[str, str] = {}
        for reader in self.reader.readers:
            storage = getattr(reader, "storage", None)
            meta = getattr(storage, "metadata", None)
            custom = getattr(meta, "custom", None)
            if custom:
                data.update({str(k): str(v) for k, v in custom.items()})
        metadata = self.path / "metadata.yaml" if self.path.is_dir() else self.path.parent / "metadata.yaml"
        if not data and metadata.is_file():
            with suppress(BagError):  # a damaged metadata.yaml of a salvaged bag: no custom data
                info = _load_yaml(metadata).get("rosbag2_bagfile_information", {}) or {}
                names = [Path(p).name for p in info.get("relative_file_paths", []) or []]
                if self.path.is_dir() or self.path.name in names:
                    data.update({str(k): str(v) for k, v in (info.get("custom_data") or {}).items()})
        return data

    def sequence_info(self) -> dict[str, Any]:
        """The recording's sequence.yaml: inside a bag directory, else beside a bag file (<stem>.yaml or
        sequence.yaml in the same folder); {} when there is none."""
        candidates = (
            [self.path / SEQUENCE_FILE]
            if self.path.is_dir()
            else [self.path.with_name(f"{self.path.stem}.{SEQUENCE_FILE}"), self.path.parent / SEQUENCE_FILE]
        )
        if self.path.is_dir():
            candidates.append(self.path.parent / f"{self.path.name}.{SEQUENCE_FILE}")
        for candidate in candidates:
            if candidate.is_file():
                return _load_yaml(candidate)
        return {}

    def exposure_time(self) -> float | None:
        """The exposure time (s) recorded with the bag (metadata custom_data, else sequence.yaml), or None."""
        value = self.custom_data().get(EXPOSURE_TIME_KEY)
        source = f"{self.path} metadata custom_data {EXPOSURE_TIME_KEY}"
        if value is None:
            value = _find_key(self.sequence_info(), "exposure_time")
            source = f"{SEQUENCE_FILE} of {self.path} (exposure_time)"
        if value is None:
            return None
        try:
            tau = float(value)
        except (TypeError, ValueError):
            raise BagError(f"{source} = {value!r} is not a number of seconds; pass --exposure-time") from None
        if not (math.isfinite(tau) and tau > 0):
            raise BagError(f"{source} = {tau} is not a positive number of seconds; pass --exposure-time")
        return tau

    def exposure_stamp(self) -> str | None:
        """What image stamps mark ('start', 'middle', 'end') if the recording says so, else None."""
        value = self.custom_data().get(EXPOSURE_STAMP_KEY)
        if value is None:
            value = _find_key(self.sequence_info(), "exposure_stamp")
        return None if value is None else str(value)

    # ------------------------------------------------------------ messages
    def messages(
        self, connections: Sequence[Connection], start_ns: int | None = None, stop_ns: int | None = None
    ) -> Iterator[BagMessage]:
        """Raw messages of ``connections`` in recording order within [start_ns, stop_ns).

        Raises BagReadError naming the last good message when the bag is damaged part-way.
        """
        count = 0
        last = "before the first message"
        iterator = self.reader.messages(connections=list(connections), start=start_ns, stop=stop_ns)
        while True:
            try:
                conn, recorded_ns, raw = next(iterator)
            except StopIteration:
                damage = self.damage
                if damage is not None and damage.reason and (stop_ns is None or stop_ns > damage.last_good_ns):
                    raise BagReadError(
                        f"{self.path} is damaged {last}: {damage.reason}; {_damage_hint(self.path)}", count
                    ) from None
                return
            except Exception as exc:  # apsw.CorruptError, rosbags ReaderError, struct/zstd errors, OSError
                raise BagReadError(
                    f"reading {self.path} failed {last}: {_describe(exc)}; {_damage_hint(self.path)}", count
                ) from exc
            message = BagMessage(conn.topic, conn.msgtype, int(recorded_ns), conn, raw, count)
            last = f"after {message.describe()}"
            count += 1
            yield message

    def deserialize(self, message: BagMessage) -> Any:
        """The message object; BagReadError naming the message when its bytes do not decode."""
        try:
            # rosbags decodes a memoryview as well as bytes; its annotation names bytes only
            return self.reader.deserialize(message.raw, message.msgtype)  # type: ignore[arg-type]
        except Exception as exc:  # rosbags SerdeError/AnyReaderError, struct.error, IndexError on short data
            raise BagReadError(
                f"{message.describe()} of {self.path} does not decode as {message.msgtype}: {_describe(exc)}; "
                f"{_damage_hint(self.path)}",
                message.index,
            ) from exc

    def first_message(self, connections: Sequence[Connection]) -> Any | None:
        """The first message of ``connections`` (deserialized), or None when there is none."""
        for message in self.messages(connections):
            return self.deserialize(message)
        return None


class OutputBag:
    """A new ROS 2 bag (sqlite3 or mcap) written with rosbags; :meth:`close` always leaves a readable bag."""

    def __init__(self, path: str | Path, storage: str = "sqlite3", *, custom_data: dict[str, str] | None = None):
        if storage not in STORAGES:
            raise BagError(f"--storage {storage!r} is not supported; use one of {', '.join(STORAGES)}")
        self.path = Path(path).expanduser()
        self.storage = storage
        self.typestore = jazzy_typestore()
        self._writer = Writer(self.path, version=Writer.VERSION_LATEST, storage_plugin=_STORAGE_PLUGINS[storage])
        for key, value in (custom_data or {}).items():
            self._writer.set_custom_data(key, value)
        try:
            self._writer.open()
        except Exception as exc:
            raise BagError(f"cannot create output bag {self.path}: {_describe(exc)}") from exc
        self._connections: dict[str, Connection] = {}
        self._copy_map: dict[tuple[int, object], Connection] = {}
        self._converters: dict[str, Any] = {}
        self.messages_written = 0
        self.closed = False

    def add_topic(self, topic: str, msgtype: str) -> None:
        """Register an output topic of a Jazzy message type."""
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=self.typestore)

    def write(self, topic: str, msg: Any, timestamp_ns: int) -> None:
        """Serialize ``msg`` (a Jazzy typestore message) to CDR and write it on a registered topic."""
        conn = self._connections[topic]
        self._writer.write(conn, int(timestamp_ns), self.typestore.serialize_cdr(msg, conn.msgtype))
        self.messages_written += 1

    def add_copies(self, source: InputBag, connections: Sequence[Connection]) -> None:
        """Prepare copying ``connections`` of ``source`` (ROS 1 messages are converted to Jazzy types)."""
        store = jazzy_typestore()
        connmap, convmap = create_connections_converters(list(connections), store, source.reader, self._writer)
        self._copy_map.update(connmap)
        self._converters.update(convmap)

    def copy(self, message: BagMessage) -> None:
        """Write an input message unchanged (converted to CDR for ROS 1) at its recording time."""
        conn = self._copy_map[(message.connection.id, message.connection.owner)]
        self._writer.write(conn, message.recorded_ns, self._converters[message.msgtype](message.raw))
        self.messages_written += 1

    def close(self) -> None:
        """Write the index and metadata.yaml (also after an interruption: what was written stays readable)."""
        if not self.closed:
            self.closed = True
            self._writer.close()

    def __enter__(self) -> OutputBag:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def check_output_path(path: Path, inputs: Sequence[Path], *, overwrite: bool, what: str, is_bag: bool) -> None:
    """Refuse an output that would overwrite an input, or an existing one without ``overwrite``.

    With ``overwrite`` an existing ROS 2 bag directory (or a plain file for CSVs) is removed; anything else
    (a folder that is not a bag, a bag output named *.bag) is refused with what to do instead.
    """
    resolved = path.expanduser().resolve()
    for source in inputs:
        src = source.expanduser().resolve()
        if resolved == src or src in resolved.parents or resolved in src.parents:
            raise BagError(f"{what} {path} would overwrite the input {source}; choose another output path")
    if is_bag and path.suffix == ".bag":
        raise BagError(
            f"{what} {path} ends in .bag, which rosbags reads as a ROS 1 bag; ROS 2 bags are directories: "
            f"name it e.g. {path.with_suffix('')}_out"
        )
    if not path.exists() and not path.is_symlink():
        return
    if not overwrite:
        raise BagError(f"{what} {path} exists; pass --overwrite to replace it or choose another path")
    if is_bag:
        if not path.is_dir() or not _looks_like_bag_dir(path):
            raise BagError(
                f"{what} {path} exists and is not a ROS 2 bag directory; it was not removed: "
                "remove it yourself or choose another path"
            )
        shutil.rmtree(path)
    elif path.is_dir():
        raise BagError(f"{what} {path} is a directory; give a file path")
    else:
        path.unlink()


def _looks_like_bag_dir(path: Path) -> bool:
    entries = list(path.iterdir())
    return all(e.is_file() and e.suffix in _BAG_FILE_SUFFIXES for e in entries)


def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(f"cannot read {path}: {_describe(exc)}; fix or remove the file") from exc
    return data if isinstance(data, dict) else {}


def _find_key(data: Any, key: str) -> Any:
    """``key`` at the top level of a mapping or one level down (e.g. camera: {exposure_time: ...})."""
    if not isinstance(data, dict):
        return None
    if key in data:
        return data[key]
    for value in data.values():
        if isinstance(value, dict) and key in value:
            return value[key]
    return None


def _describe(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _damage_hint(path: Path) -> str:
    return (
        "the bag is truncated or corrupt (a recording that was not closed cleanly?); "
        f"re-record it, or repair it (ros2 bag reindex {path.parent if path.is_file() else path})"
    )


__all__ = [
    "CAMERA_INFO_TYPES",
    "EXPOSURE_TIME_KEY",
    "IMAGE_TYPES",
    "IMU_TYPES",
    "STORAGES",
    "TWIST_TYPES",
    "BagError",
    "BagMessage",
    "BagReadError",
    "InputBag",
    "OutputBag",
    "TopicError",
    "check_output_path",
    "jazzy_typestore",
    "stamp_seconds",
]
