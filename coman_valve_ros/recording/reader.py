"""Reading project bags (complete, truncated or corrupt) record by record, and recovering them.

Pure module (no rclpy). :class:`BagReader` walks the MCAP data section itself (record framing:
opcode u8, length u64, body) so that any damage is reported with the file and the byte offset of the
first bad record (:class:`BagCorruptError`). With ``recover=True`` it yields everything readable
instead: chunks whose framing is intact but whose content is bad (CRC, decompression) are skipped and
reading goes on; a broken framing (truncation, garbage length) ends the readable part.
Messages come in file order, which for our recorder is arrival order.
"""
from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO

import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from .qos import QosDict, parse_qos_yaml
from .writer import RecorderOptions, Recorder, RecorderError


def _decompression_errors() -> tuple[type[BaseException], ...]:
    """The exception types a damaged zstd chunk raises (mcap decompresses with zstandard when installed)."""
    try:
        import zstandard
    except ImportError:
        return ()
    return (zstandard.ZstdError,)


_DECOMPRESSION_ERRORS = _decompression_errors()

MAGIC = b'\x89MCAP0\r\n'


class BagError(RuntimeError):
    """A bag cannot be opened (no such file, not an MCAP, no .mcap in the directory)."""


class BagCorruptError(BagError):
    """The bag is truncated or corrupt at ``offset`` [bytes] of ``file``."""

    def __init__(self, file: Path, offset: int, reason: str) -> None:
        super().__init__(f'{file}: corrupt or truncated at byte offset {offset}: {reason}')
        self.file = Path(file)
        self.offset = offset
        self.reason = reason


@dataclass
class TopicInfo:
    """One topic of a bag: type, schema text, offered QoS list, type hash, messages seen."""

    name: str
    type_name: str
    schema_encoding: str
    schema_text: str
    offered_qos: list[QosDict]
    type_hash: str
    count: int = 0
    message_encoding: str = 'cdr'     # of the channel: what ROS 2 replay can publish is 'cdr' only


@dataclass(frozen=True)
class RawMessage:
    """A serialised message as stored: topic, type, times [ns], CDR bytes."""

    topic: str
    type_name: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


@dataclass
class ScanResult:
    """What a full pass found: topics with counts, time span [ns], the problems met (recover mode)."""

    topics: dict[str, TopicInfo] = field(default_factory=dict)
    start_ns: int | None = None
    end_ns: int | None = None
    problems: list[BagCorruptError] = field(default_factory=list)
    complete: bool = False          # reached DataEnd/Footer

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


def resolve_mcap(path: str | Path) -> Path:
    """The MCAP file of a bag given as a directory (rosbag2 layout) or a ``.mcap`` file."""
    path = Path(path)
    if path.is_dir():
        meta = path / 'metadata.yaml'
        if meta.is_file():
            try:
                info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
                listed = info.get('relative_file_paths', [])
                files = [path / Path(f).name for f in listed]
            except (yaml.YAMLError, KeyError, TypeError, AttributeError, ValueError, OSError):
                files = []  # unreadable or malformed metadata: fall back to globbing; the MCAP itself is the truth
            if len(files) > 1:
                raise BagError(f'{path}: a bag split into {len(files)} files ({[f.name for f in files]}); '
                               'this reader reads one file: give the .mcap file to read')
            if files and files[0].is_file():
                return files[0]
        found = sorted(path.glob('*.mcap'))
        if not found:
            raise BagError(f'{path}: no .mcap file in bag directory')
        return found[0]
    if not path.is_file():
        raise BagError(f'{path}: no such bag file or directory')
    return path


class BagReader:
    """Iterates a bag's messages; see the module docstring for the error/recover semantics."""

    def __init__(self, path: str | Path, recover: bool = False) -> None:
        self.mcap_path = resolve_mcap(path)
        self.recover = recover
        self.file_size = self.mcap_path.stat().st_size
        self.result = ScanResult()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}

    # --- record framing -----------------------------------------------------------------------
    def _corrupt(self, offset: int, reason: str) -> BagCorruptError:
        return BagCorruptError(self.mcap_path, offset, reason)

    def _records(self, f: BinaryIO) -> Iterator[tuple[int, int, bytes]]:
        """(offset, opcode, body) of every top-level record of the data section."""
        magic = f.read(8)
        if magic != MAGIC:
            raise self._corrupt(0, 'not an MCAP file (bad magic)' if len(magic) == 8 else 'file too short')
        while True:
            offset = f.tell()
            head = f.read(9)
            if not head:
                raise self._corrupt(offset, 'file ends without data-end/footer (recording not '
                                    'finalised: killed or still running?)')
            if len(head) < 9:
                raise self._corrupt(offset, f'record header cut after {len(head)} of 9 bytes')
            opcode, length = struct.unpack('<BQ', head)
            if opcode == 0 or opcode > 0x0F:
                raise self._corrupt(offset, f'invalid record opcode 0x{opcode:02x}')
            if offset + 9 + length > self.file_size:
                raise self._corrupt(offset, f'record (opcode 0x{opcode:02x}) of {length} bytes runs past '
                                    f'the end of the file ({self.file_size} bytes): truncated')
            body = f.read(length)
            yield offset, opcode, body
            if opcode == Opcode.DATA_END:
                # Messages are complete; a missing footer still makes the file unreadable for others.
                f.seek(max(self.file_size - 8, 0))
                if self.file_size < offset + 9 + length + 37 or f.read(8) != MAGIC:
                    raise self._corrupt(self.file_size, 'summary section/footer truncated (all '
                                        'messages are readable; recover_bag rewrites the file)')
                return
            if opcode == Opcode.FOOTER:
                return

    # --- content ------------------------------------------------------------------------------
    def _add_schema(self, schema: Schema) -> None:
        self._schemas[schema.id] = schema

    def _add_channel(self, channel: Channel) -> None:
        self._channels[channel.id] = channel
        if channel.topic not in self.result.topics:
            schema = self._schemas.get(channel.schema_id)
            try:
                offered = parse_qos_yaml(channel.metadata.get('offered_qos_profiles', ''))
            except (yaml.YAMLError, ValueError, TypeError):
                offered = []        # foreign or damaged metadata: the QoS is unknown, the messages are not
            self.result.topics[channel.topic] = TopicInfo(
                name=channel.topic,
                type_name=schema.name if schema else '',
                schema_encoding=schema.encoding if schema else '',
                schema_text=schema.data.decode(errors='replace') if schema else '',
                offered_qos=offered,
                type_hash=channel.metadata.get('topic_type_hash', ''),
                message_encoding=channel.message_encoding)

    def _message(self, msg: Message, offset: int) -> RawMessage:
        channel = self._channels.get(msg.channel_id)
        if channel is None:
            raise self._corrupt(offset, f'message on unknown channel id {msg.channel_id}')
        info = self.result.topics[channel.topic]
        return RawMessage(channel.topic, info.type_name, msg.log_time, msg.publish_time, msg.sequence,
                          bytes(msg.data))

    def _parse(self, opcode: int, body: bytes, offset: int) -> Iterator[RawMessage]:
        stream = ReadDataStream(BytesIO(body))
        if opcode == Opcode.SCHEMA:
            self._add_schema(Schema.read(stream))
        elif opcode == Opcode.CHANNEL:
            self._add_channel(Channel.read(stream))
        elif opcode == Opcode.MESSAGE:
            yield self._message(Message.read(stream, len(body)), offset)
        elif opcode == Opcode.CHUNK:
            records = breakup_chunk(Chunk.read(stream), validate_crc=True)
            # Parse the whole chunk before yielding so a bad chunk yields nothing (all or none).
            out: list[RawMessage] = []
            for rec in records:
                if isinstance(rec, Schema):
                    self._add_schema(rec)
                elif isinstance(rec, Channel):
                    self._add_channel(rec)
                elif isinstance(rec, Message):
                    out.append(self._message(rec, offset))
            yield from out
        # Other records (indexes, attachments, metadata, statistics) carry no messages.

    def messages(self, topics: set[str] | None = None) -> Iterator[RawMessage]:
        """Every message (of ``topics`` if given) in file order; one pass, fills :attr:`result`."""
        self.result = ScanResult()
        self._schemas.clear()
        self._channels.clear()
        if self.recover:
            self._preload_from_summary()
        try:
            f = open(self.mcap_path, 'rb')  # noqa: SIM115 - opened apart from 'with' to report its OSError alone
        except OSError as err:        # permissions, a directory named *.mcap, ...: a user error, no traceback
            raise BagError(f'{self.mcap_path}: cannot read: {err.strerror or err}') from err
        with f:
            records = self._records(f)
            while True:
                try:
                    offset, opcode, body = next(records)
                except StopIteration:
                    self.result.complete = True
                    return
                except BagCorruptError as err:
                    if not self.recover:
                        raise
                    self.result.problems.append(err)
                    return
                try:
                    parsed = list(self._parse(opcode, body, offset))
                except BagCorruptError as err:
                    if not self.recover:
                        raise
                    self.result.problems.append(err)
                    continue
                except (McapError, ValueError, struct.error, UnicodeDecodeError, EOFError, RuntimeError,
                        MemoryError, *_DECOMPRESSION_ERRORS) as exc:
                    # (a damaged compressed chunk: zstandard.ZstdError, lz4's RuntimeError, or a huge size field)
                    err = self._corrupt(offset, f'bad record (opcode 0x{opcode:02x}): '
                                        f'{type(exc).__name__}: {exc}')
                    if not self.recover:
                        raise err from exc
                    self.result.problems.append(err)
                    continue
                r = self.result
                for msg in parsed:
                    r.topics[msg.topic].count += 1
                    r.start_ns = msg.log_time if r.start_ns is None else min(r.start_ns, msg.log_time)
                    r.end_ns = msg.log_time if r.end_ns is None else max(r.end_ns, msg.log_time)
                    if topics is None or msg.topic in topics:
                        yield msg

    def _read_summary(self) -> Any:
        """The MCAP summary section, or None (no footer, no summary, unreadable)."""
        try:
            with open(self.mcap_path, 'rb') as f:
                if f.read(8) != MAGIC:
                    return None
                f.seek(0)
                return make_reader(f).get_summary()
        except (McapError, OSError, ValueError, struct.error, StopIteration, EOFError):
            return None

    def _preload_from_summary(self) -> None:
        """Schemas and channels from the summary, so that damage to the chunk holding a channel
        record does not make that channel's later messages unreadable (recover mode)."""
        summ = self._read_summary()
        if summ is None:
            return
        self._schemas.update(summ.schemas)
        for channel in summ.channels.values():
            self._add_channel(channel)

    def scan(self) -> ScanResult:
        """Read everything once (no message kept); returns topics, counts, span, problems."""
        for _ in self.messages():
            pass
        return self.result

    def summary(self) -> ScanResult:
        """Topics, counts and span, from the MCAP summary section when the file has one (fast),
        else from a full :meth:`scan` (which, without ``recover``, raises on the first damage).
        ``complete`` is True only for the summary path; the summary does not prove chunk integrity."""
        summ = self._read_summary()
        if summ is None or summ.statistics is None:
            return self.scan()
        result = ScanResult(complete=True)
        self._schemas = dict(summ.schemas)
        self._channels.clear()
        saved, self.result = self.result, result
        try:
            for channel in summ.channels.values():
                self._add_channel(channel)
        finally:
            self.result = saved
        for cid, count in summ.statistics.channel_message_counts.items():
            channel = summ.channels.get(cid)
            if channel is not None:
                result.topics[channel.topic].count += count
        if summ.statistics.message_count:
            result.start_ns = summ.statistics.message_start_time
            result.end_ns = summ.statistics.message_end_time
        return result


def read_messages(path: str | Path, topics: set[str] | None = None,
                  recover: bool = False) -> Iterator[RawMessage]:
    """Shorthand for ``BagReader(path, recover).messages(topics)``."""
    return BagReader(path, recover=recover).messages(topics)


@dataclass
class RecoveryReport:
    """Result of :func:`recover_bag`: where the repaired bag is, what was kept and what was wrong."""

    output: Path
    counts: dict[str, int]
    problems: list[BagCorruptError]


def recover_bag(path: str | Path, output: str | Path | None = None,
                options: RecorderOptions | None = None) -> RecoveryReport:
    """Rewrite the readable part of a (killed, truncated or corrupt) bag into a complete new bag.

    ``output`` defaults to ``<bag dir>_recovered`` next to the input. The result has a footer,
    indexes and metadata.yaml, so any rosbag2/MCAP reader (e.g. ``rosbags``) opens it.
    """
    reader = BagReader(path, recover=True)
    src_dir = reader.mcap_path.parent
    out_dir = Path(output) if output is not None else src_dir.with_name(src_dir.name + '_recovered')
    if out_dir.resolve() == src_dir.resolve():
        raise RecorderError('recover_bag output must differ from the input bag directory')
    recorder = Recorder(out_dir, options or RecorderOptions(flush_period=3600.0))
    try:
        for msg in reader.messages():
            if not recorder.has_topic(msg.topic):
                info = reader.result.topics[msg.topic]
                recorder.add_topic(msg.topic, info.type_name, info.offered_qos, info.type_hash,
                                   definition=info.schema_text)
            recorder.write(msg.topic, msg.data, msg.log_time, msg.publish_time, msg.sequence)
        # Topics with a channel but no readable message are kept too (count 0).
        for name, info in reader.result.topics.items():
            if not recorder.has_topic(name) and info.type_name:
                recorder.add_topic(name, info.type_name, info.offered_qos, info.type_hash,
                                   definition=info.schema_text)
    finally:
        summary = recorder.close()
    return RecoveryReport(out_dir, summary.counts, reader.result.problems)
