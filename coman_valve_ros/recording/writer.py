"""A rosbag2-compatible MCAP bag writer for already-serialised (CDR) messages.

Pure module (no rclpy): :class:`Recorder` is what ``recorder_node`` drives from its raw subscriptions,
and what an in-process user (the scenario runner) can drive directly.

Layout written (rosbag2 Jazzy, metadata version 9)::

    <output_dir>/<run_name>/<run_name>_0.mcap     profile "ros2", schemas "ros2msg", channels "cdr"
    <output_dir>/<run_name>/metadata.yaml          written by close()

Crash bound: messages are appended to an in-memory chunk that is compressed and written (and the
file object flushed to the OS) when it exceeds ``chunk_size`` bytes or when ``flush_period`` seconds
of wall time have passed since the last flush (checked on every write and by :meth:`maybe_flush`,
which the node calls from a timer). A SIGKILL therefore loses at most the messages received in the
last ``flush_period`` seconds (plus one timer period of the caller) and never anything older; the
killed file has no footer/summary and no metadata.yaml, and :func:`coman_valve_ros.recording.reader.
recover_bag` rewrites its readable part into a complete bag. Data handed to the OS survives a process
kill; only with ``fsync=True`` does it also survive a power loss.
"""
from __future__ import annotations

import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import yaml
from mcap.writer import CompressionType, Writer

from .msgdefs import MessageDefinitionError, MessageDefinitionSource
from .qos import QosDict, qos_yaml

METADATA_VERSION = 9            # rosbag2 Jazzy
ROS_DISTRO = 'jazzy'
PROFILE = 'ros2'
LIBRARY = 'coman_valve_ros recorder (mcap-python)'
COMPRESSIONS = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, 'none': CompressionType.NONE}


class RecorderError(RuntimeError):
    """Misuse of the recorder (closed bag, unknown topic, existing output, bad option)."""


def default_run_name(prefix: str = 'run') -> str:
    """``<prefix>_YYYYmmdd_HHMMSS`` in local time."""
    return f'{prefix}_{datetime.now().strftime("%Y%m%d_%H%M%S")}'


@dataclass(frozen=True)
class RecorderOptions:
    """Storage options.

    compression: 'zstd' | 'lz4' | 'none' (MCAP chunk compression, metadata compression_mode stays '').
    chunk_size: uncompressed chunk size that triggers a write [bytes].
    flush_period: longest time a received message stays in memory only [s] (the SIGKILL loss bound).
    fsync: also fsync the file at each flush (survives power loss; costs disk latency).
    """

    compression: str = 'zstd'
    chunk_size: int = 4 * 1024 * 1024
    flush_period: float = 1.0
    fsync: bool = False

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise RecorderError(f'compression {self.compression!r} not one of {sorted(COMPRESSIONS)}')
        if self.chunk_size < 1024:
            raise RecorderError(f'chunk_size {self.chunk_size} B too small (>= 1024 B)')
        if not self.flush_period > 0.0:
            raise RecorderError(f'flush_period {self.flush_period} s must be > 0')


@dataclass
class TopicRecord:
    """One recorded topic (a rosbag2 connection)."""

    name: str
    type_name: str
    offered_qos: list[QosDict]
    type_hash: str
    channel_id: int
    count: int = 0


@dataclass
class BagSummary:
    """What a closed recording holds: per-topic counts and the time span [ns]."""

    path: Path
    mcap_path: Path
    counts: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


class Recorder:
    """Writes serialised messages of any number of topics into one rosbag2-style MCAP bag.

    Thread-safe (one lock) so an in-process user may write from several threads.
    """

    def __init__(self, bag_dir: str | Path, options: RecorderOptions | None = None,
                 definitions: MessageDefinitionSource | None = None) -> None:
        self.options = options or RecorderOptions()
        self.path = Path(bag_dir).absolute()
        if self.path.exists() and any(self.path.iterdir()):
            raise RecorderError(f'output bag directory {self.path} exists and is not empty')
        self.path.mkdir(parents=True, exist_ok=True)
        self.mcap_path = self.path / f'{self.path.name}_0.mcap'
        self._definitions = definitions or MessageDefinitionSource()
        self._lock = threading.Lock()
        try:
            # exclusive: a second recorder given the same folder at the same moment must not share the file
            self._file = open(self.mcap_path, 'xb')  # noqa: SIM115 - closed in close()
        except FileExistsError:
            raise RecorderError(f'output bag directory {self.path} exists and is not empty') from None
        self._writer = Writer(self._file, chunk_size=self.options.chunk_size,
                              compression=COMPRESSIONS[self.options.compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._writer.add_metadata('rosbag2', {'ROS_DISTRO': ROS_DISTRO})  # as rosbag2 writes it
        self._file.flush()
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, TopicRecord] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._last_flush = time.monotonic()
        self._closed = False
        self.flushes = 0
        self.warnings: list[str] = []

    @classmethod
    def create(cls, output_dir: str | Path = 'bags', run_name: str | None = None,
               options: RecorderOptions | None = None) -> 'Recorder':
        """A recorder writing ``<output_dir>/<run_name>/``.

        Without a run name: ``run_<YYYYmmdd_HHMMSS>``, with ``_1``, ``_2``... appended if that folder
        already exists (two runs started in the same second). An explicit name that exists and is not
        empty is refused (:class:`RecorderError`), never overwritten.
        """
        if run_name:
            return cls(Path(output_dir) / run_name, options)
        base = default_run_name()
        for k in range(1000):
            candidate = Path(output_dir) / (base if k == 0 else f'{base}_{k}')
            if candidate.exists():
                continue
            try:
                return cls(candidate, options)
            except RecorderError:
                continue    # another recorder took this name between the check and the file (same second)
        raise RecorderError(f'no free run name {base}[_k] under {output_dir}')

    # --- topics -------------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicRecord]:
        return dict(self._topics)

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    def add_topic(self, name: str, type_name: str, offered_qos: Sequence[QosDict] = (),
                  type_hash: str | None = None, definition: str | None = None) -> TopicRecord:
        """Register a topic: its schema (complete ros2msg text, looked up if not given) and channel.

        ``offered_qos`` is the list of the publishers' profiles; it goes identically into the channel
        metadata and metadata.yaml. A type without an installed .msg is recorded with an empty definition (a
        warning in :attr:`warnings`).
        """
        with self._lock:
            self._check_open()
            if name in self._topics:
                existing = self._topics[name]
                if existing.type_name != type_name:
                    raise RecorderError(f'topic {name} already recorded as {existing.type_name}, '
                                        f'not {type_name}')
                return existing
            if type_name not in self._schemas:
                try:
                    text = definition if definition is not None else self._definitions.full_text(type_name)
                except MessageDefinitionError as err:
                    # Record anyway (losing data is worse), with an empty definition as rosbag2 does: the
                    # schema still carries the type name, which MCAP channels do not (schema id 0 lost it).
                    self.warnings.append(f'{name}: {err}; recorded without its message definition')
                    text = ''
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding='ros2msg', data=text.encode())
            if type_hash is None:
                type_hash = self._definitions.type_hash(type_name)
            profiles = [dict(p) for p in offered_qos]
            metadata = {'offered_qos_profiles': qos_yaml(profiles)}
            if type_hash:
                metadata['topic_type_hash'] = type_hash
            channel_id = self._writer.register_channel(
                topic=name, message_encoding='cdr', schema_id=self._schemas[type_name], metadata=metadata)
            record = TopicRecord(name, type_name, profiles, type_hash, channel_id)
            self._topics[name] = record
            # mcap-python puts schema/channel records into the open chunk: write that chunk now, so a
            # channel is on disk before its messages (a killed recording stays decodable).
            self._flush_locked()
            return record

    # --- data ---------------------------------------------------------------------------------
    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialised message received at ``log_time_ns`` [ns] (the bag's time axis)."""
        with self._lock:
            self._check_open()
            record = self._topics.get(topic)
            if record is None:
                raise RecorderError(f'topic {topic} not added to the recorder')
            log_time_ns = int(log_time_ns)
            self._writer.add_message(channel_id=record.channel_id, log_time=log_time_ns, data=data,
                                     publish_time=int(log_time_ns if publish_time_ns is None
                                                      else publish_time_ns),
                                     sequence=sequence & 0xFFFFFFFF)
            record.count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            self._end_ns = max(self._end_ns, log_time_ns)
            if time.monotonic() - self._last_flush >= self.options.flush_period:
                self._flush_locked()

    def maybe_flush(self) -> bool:
        """Flush if ``flush_period`` has passed since the last flush; returns whether it flushed."""
        with self._lock:
            if self._closed or time.monotonic() - self._last_flush < self.options.flush_period:
                return False
            self._flush_locked()
            return True

    def flush(self) -> None:
        """Write the open chunk and hand everything to the OS now."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def _flush_locked(self) -> None:
        self._writer.flush()  # finalises the open chunk (if any) and flushes the file object
        if self.options.fsync:
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()
        self.flushes += 1

    # --- closing ------------------------------------------------------------------------------
    @property
    def counts(self) -> dict[str, int]:
        return {name: t.count for name, t in self._topics.items()}

    def summary(self) -> BagSummary:
        return BagSummary(self.path, self.mcap_path, self.counts, self._start_ns or 0, self._end_ns)

    def close(self) -> BagSummary:
        """Finish the MCAP (summary, footer) and write metadata.yaml; idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                try:
                    self._writer.finish()
                    self._file.flush()
                    if self.options.fsync:
                        os.fsync(self._file.fileno())
                finally:
                    # Whatever failed (disk full): the file is closed and metadata.yaml still written, so the
                    # bag is readable with recover_bag; the error goes on to the caller.
                    try:
                        self._file.close()
                    finally:
                        write_metadata(self.path, [self.mcap_path.name], list(self._topics.values()),
                                       self._start_ns or 0, self._end_ns)
        return self.summary()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise RecorderError(f'recorder of {self.path} is closed')

    def __enter__(self) -> 'Recorder':
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def metadata_dict(files: Sequence[str], topics: Sequence[TopicRecord], start_ns: int,
                  end_ns: int) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9) for one-file bags."""
    count = sum(t.count for t in topics)
    start = start_ns if count else 0
    duration = max(0, end_ns - start_ns) if count else 0
    return {'rosbag2_bagfile_information': {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t.name, 'type': t.type_name, 'serialization_format': 'cdr',
                                'offered_qos_profiles': t.offered_qos,
                                'type_description_hash': t.type_hash},
             'message_count': t.count}
            for t in topics],
        # Compression happens inside MCAP chunks: rosbag2 reports no bag-level compression then.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': list(files),
        'files': [{'path': f, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count} for f in files],
        'custom_data': None,
        'ros_distro': ROS_DISTRO,
    }}


def write_metadata(bag_dir: Path, files: Sequence[str], topics: Sequence[TopicRecord], start_ns: int,
                   end_ns: int) -> Path:
    """Write ``metadata.yaml`` atomically (temp file + rename); returns its path."""
    path = Path(bag_dir) / 'metadata.yaml'
    tmp = path.with_suffix('.yaml.tmp')
    tmp.write_text(yaml.safe_dump(metadata_dict(files, topics, start_ns, end_ns),
                                  default_flow_style=False, sort_keys=False))
    os.replace(tmp, path)
    return path
