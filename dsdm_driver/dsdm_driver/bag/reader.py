"""Read rosbag2 MCAP bags: ours and rosbag2's (metadata v4..v9, with or without metadata.yaml,
a bag directory or a bare .mcap, one or several `rosbag2` metadata records).

`open_bag(path)` checks what it can up front (the path exists, every file is MCAP, metadata.yaml
parses) and raises BagError with a one-line message naming the file. `Bag.messages()` then reads
each file linearly with mcap's StreamReader, record by record (no summary needed), so a file cut
short by SIGKILL or a disk-full is read up to its last whole chunk; what went wrong is added to `Bag.problems` (file and
byte offset) instead of raising, and iteration ends cleanly. Messages come out in log_time order
(a reorder window absorbs small interleavings between chunks; files are read in bag order).

`Bag.describe()` gives what `ros2 bag info` prints: from metadata.yaml when the bag has one
(like rosbag2), else from each file's summary, else from a scan.
No rclpy import here.
"""
from __future__ import annotations

import glob
import heapq
import os
import re
import struct
from typing import Iterable, Iterator, NamedTuple

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

from . import metadata as md

MAGIC = b'\x89MCAP0\r\n'
_HDR = struct.Struct('<BQ')
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4
DEFAULT_REORDER_WINDOW_NS = 500_000_000


class BagError(Exception):
    """A bag that cannot be opened at all; str() is the user-facing one-line reason."""


class BagMessage(NamedTuple):
    topic: str
    type: str
    data: bytes
    log_time: int
    publish_time: int
    sequence: int


class TopicInfo(NamedTuple):
    name: str
    type: str
    serialization_format: str
    offered_qos_profiles: list
    type_description_hash: str
    message_count: int


def _channel_topic(ch: Channel, schemas: dict) -> TopicInfo:
    s = schemas.get(ch.schema_id)
    try:
        qos = md.decode_qos_list(ch.metadata.get('offered_qos_profiles', ''))
    except md.MetadataError:
        qos = []
    return TopicInfo(ch.topic, s.name if s else '', ch.message_encoding, qos,
                     ch.metadata.get('topic_type_hash', ''), 0)


class McapFile:
    """One MCAP file read linearly. After `scan()`: channels, schemas, rosbag2 records, whether
    it was finalised (footer + magic), the end of the readable data, and a problem (or None)."""

    def __init__(self, path: str):
        self.path = path
        self.size = os.path.getsize(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.rosbag2_records: list[dict] = []
        self.finalised = False
        self.problem: str | None = None
        self.readable_end = 0
        self.messages_read = 0

    def _fail(self, offset: int, what: str) -> None:
        self.problem = (f'{self.path}: {what} at byte offset {offset} (of {self.size}); '
                        f'{self.messages_read} messages read before it')

    def scan(self, want=None) -> Iterator[tuple[Message, Channel]]:
        """Yield (Message, Channel) in file order; `want(channel)` filters channels.

        The records come from mcap's StreamReader (record by record, no summary needed), one
        top-level record at a time (chunks emitted whole, then broken up with their CRC
        checked), over a file that refuses short reads: so `readable_end` is the end of the
        last whole record, and a cut or corrupt record becomes one problem naming its offset,
        after everything before it was yielded."""
        try:
            f = open(self.path, 'rb', buffering=1 << 20)
        except OSError as e:
            self.problem = f'{self.path}: cannot open ({e.strerror})'
            return
        with f:
            records = StreamReader(_StrictFile(f), emit_chunks=True,
                                   record_size_limit=None).records
            footer = False
            try:
                for record in records:
                    for item in self._record(record, want):
                        self.messages_read += 1
                        yield item
                    self.readable_end = f.tell()
                    footer = footer or isinstance(record, Footer)
            except EndOfFile:
                self._cut_short(f, footer)
                return
            except (InvalidMagic, CRCValidationError, _Corrupt, McapError, struct.error,
                    UnicodeDecodeError, ValueError, KeyError, EOFError) as e:
                self._failed(f, footer, e)
                return
            self.finalised = True

    def _record(self, record, want):
        """The messages of one top-level record (a chunk's, broken up); registers schemas,
        channels and rosbag2 metadata records on the way."""
        if isinstance(record, Chunk):
            return [item for r in breakup_chunk(record, validate_crc=True)
                    for item in self._record(r, want)]
        if isinstance(record, Message):
            ch = self.channels.get(record.channel_id)
            if ch is None:
                raise _Corrupt(f'message on unknown channel {record.channel_id}')
            return [(record, ch)] if want is None or want(ch) else []
        if isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif isinstance(record, Metadata) and record.name == 'rosbag2':
            self.rosbag2_records.append(dict(record.metadata))
        return ()

    def _record_at(self, f, offset: int):
        """(opcode name, declared length or None) of the record starting at `offset`."""
        f.seek(offset)
        head = f.read(9)
        if len(head) < 9:
            return None, None
        opcode, length = _HDR.unpack(head)
        return _opname(opcode), length

    def _cut_short(self, f, footer: bool) -> None:
        pos = self.readable_end
        if footer:
            self._fail(pos, 'the footer is not followed by the closing magic')
        elif pos == 0:
            self._fail(0, 'not an MCAP file (no magic)')
        elif pos >= self.size:
            self.problem = (f'{self.path}: not finalised (the recording was interrupted: no '
                            f'summary/footer); read up to byte offset {pos}, '
                            f'{self.messages_read} messages')
        else:
            name, length = self._record_at(f, pos)
            if name is None:
                self._fail(pos, 'not finalised: the file ends inside a record header')
            else:
                self._fail(pos, f'not finalised or truncated: the file ends inside a {name} '
                                f'record ({length} bytes, {self.size - pos - 9} present)')

    def _failed(self, f, footer: bool, e: Exception) -> None:
        pos = self.readable_end
        if isinstance(e, InvalidMagic):
            self._fail(pos, 'the footer is not followed by the closing magic' if footer
                       else 'not an MCAP file (bad magic)')
            return
        name, _ = self._record_at(f, pos)
        if isinstance(e, CRCValidationError):
            what = 'corrupt data (CRC mismatch)'
        elif isinstance(e, _Corrupt):
            what = str(e)
        else:
            what = f'corrupt record ({type(e).__name__}: {e})'
        self._fail(pos, f'{what} in a {name} record')

    # ---- summary (finalised files only) ---------------------------------------------------
    def read_summary(self):
        """(schemas, channels, statistics, rosbag2 records) from the summary section, or None
        when the file has no valid footer/summary."""
        from mcap.reader import SeekingReader
        if self.size < 8 + _FOOTER_LEN + 9 + 8:
            return None
        try:
            with open(self.path, 'rb') as f:
                f.seek(self.size - 8)
                if f.read(8) != MAGIC:
                    return None
                f.seek(0)
                if f.read(8) != MAGIC:
                    return None
                f.seek(0)
                r = SeekingReader(f, validate_crcs=False)
                summary = r.get_summary()
                if summary is None or summary.statistics is None:
                    return None
                records = [dict(m.metadata) for m in r.iter_metadata() if m.name == 'rosbag2']
                return summary.schemas, summary.channels, summary.statistics, records
        except (McapError, OSError, struct.error, UnicodeDecodeError, ValueError, KeyError,
                EOFError):
            return None


class _Corrupt(Exception):
    pass


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f'unknown (opcode 0x{opcode:02x})'


class _StrictFile:
    """A binary file whose read(n) gives n bytes or raises EndOfFile (never fewer): a record
    cut short then fails where it starts instead of being read with part of its data."""

    def __init__(self, f):
        self._f = f

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n > 0 and len(data) < n:
            raise EndOfFile()
        return data


def _file_index(path: str) -> tuple:
    m = re.search(r'_(\d+)\.mcap$', path)
    return (int(m.group(1)) if m else -1, path)


def _check_magic(path: str) -> None:
    try:
        with open(path, 'rb') as f:
            head = f.read(8)
    except OSError as e:
        raise BagError(f'cannot read {path}: {e.strerror}') from None
    if head != MAGIC:
        if head == b'SQLite f':
            raise BagError(f'{path} is an SQLite3 bag; only MCAP bags are supported')
        raise BagError(f'{path} is not an MCAP file (it does not start with the MCAP magic)')


def _merge_rosbag2_records(records: list[dict], source: str) -> tuple[dict | None, str]:
    """rosbag2's read_metadata(): every `rosbag2` record is decoded in turn (the last
    serialized_metadata wins; an older record may carry only ROS_DISTRO)."""
    parsed, distro = None, ''
    for rec in records:
        text = rec.get('serialized_metadata', '')
        if text:
            try:
                parsed = md.parse_metadata(text, source=f'{source} (rosbag2 record)',
                                           wrapped=False)
                distro = parsed.get('ros_distro') or distro
            except md.MetadataError:
                pass
        if rec.get('ROS_DISTRO'):
            distro = rec['ROS_DISTRO']
    return parsed, distro


class Bag:
    """An opened bag: `files` (absolute paths, in order), `metadata` (parsed metadata.yaml or
    None), `problems` (filled by messages() / describe())."""

    def __init__(self, path: str, files: list[str], metadata: dict | None, root: str):
        self.path = path
        self.root = root
        self.files = files
        self.metadata = metadata
        self.problems: list[str] = []
        self.topics: dict[str, TopicInfo] = {}   # filled while scanning
        self.finalised: dict[str, bool] = {}

    # ---- messages -------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None, start_time: int | None = None,
                 reorder_window_ns: int = DEFAULT_REORDER_WINDOW_NS) -> Iterator[BagMessage]:
        """Every readable message (optionally only `topics`, only log_time >= start_time), in
        log_time order. Problems found on the way go to self.problems."""
        wanted = set(topics) if topics is not None else None
        self.problems = []

        def want(ch):
            return wanted is None or ch.topic in wanted

        def raw() -> Iterator[BagMessage]:
            for path in self.files:
                mf = McapFile(path)
                types: dict[int, str] = {}
                for m, ch in mf.scan(want):
                    t = types.get(ch.id)
                    if t is None:
                        s = mf.schemas.get(ch.schema_id)
                        t = types[ch.id] = s.name if s else ''
                        if ch.topic not in self.topics:
                            self.topics[ch.topic] = _channel_topic(ch, mf.schemas)
                    if start_time is not None and m.log_time < start_time:
                        continue
                    yield BagMessage(ch.topic, t, m.data, m.log_time, m.publish_time,
                                     m.sequence)
                self.finalised[path] = mf.finalised
                if mf.problem:
                    self.problems.append(mf.problem)

        return _reorder(raw(), reorder_window_ns)

    def read_all(self, topics=None) -> dict[str, list[BagMessage]]:
        """{topic: [BagMessage, ...]} for small bags (tests, reports)."""
        out: dict[str, list[BagMessage]] = {}
        for m in self.messages(topics):
            out.setdefault(m.topic, []).append(m)
        return out

    # ---- info -----------------------------------------------------------------------------
    def describe(self) -> dict:
        """What `ros2 bag info` shows: {files, bag_size, storage_id, ros_distro, duration_ns,
        start_ns, message_count, topics [TopicInfo], finalised {file: bool}, version,
        problems [str], source ('metadata.yaml' | 'summary' | 'scan')}."""
        self.problems = []
        size = sum(os.path.getsize(p) for p in self.files)
        rel = [os.path.relpath(p, self.root) for p in self.files]
        if self.metadata is not None:
            m = self.metadata
            fin = {}
            for p in self.files:
                mf = McapFile(p)
                fin[p] = mf.read_summary() is not None
                if not fin[p]:
                    self.problems.append(f'{p}: not finalised (no summary/footer)')
            topics = [TopicInfo(t['name'], t['type'], t['serialization_format'],
                                t['offered_qos_profiles'], t['type_description_hash'],
                                t['message_count']) for t in m['topics']]
            return {'files': m['relative_file_paths'] or rel, 'bag_size': size,
                    'storage_id': m['storage_identifier'], 'ros_distro': m['ros_distro'],
                    'duration_ns': m['duration_ns'] if m['message_count'] else 0,
                    'start_ns': m['starting_time_ns'] if m['message_count'] else 0,
                    'message_count': m['message_count'], 'topics': topics,
                    'finalised': fin, 'version': m['version'], 'problems': self.problems,
                    'source': 'metadata.yaml'}
        counts: dict[str, int] = {}
        infos: dict[str, TopicInfo] = {}
        start, end, total, fin, distro, version = None, None, 0, {}, '', None
        source = 'summary'
        for p in self.files:
            mf = McapFile(p)
            s = mf.read_summary()
            if s is not None:
                schemas, channels, stats, records = s
                fin[p] = True
                for cid, ch in channels.items():
                    info = infos.setdefault(ch.topic, _channel_topic(ch, schemas))
                    counts[info.name] = counts.get(info.name, 0) + \
                        stats.channel_message_counts.get(cid, 0)
                if stats.message_count:
                    start = stats.message_start_time if start is None else min(
                        start, stats.message_start_time)
                    end = stats.message_end_time if end is None else max(
                        end, stats.message_end_time)
                total += stats.message_count
            else:
                source = 'scan'
                records = None
                for m, ch in mf.scan():
                    info = infos.get(ch.topic)
                    if info is None:
                        info = infos[ch.topic] = _channel_topic(ch, mf.schemas)
                    counts[ch.topic] = counts.get(ch.topic, 0) + 1
                    start = m.log_time if start is None else min(start, m.log_time)
                    end = m.log_time if end is None else max(end, m.log_time)
                    total += 1
                for ch in mf.channels.values():
                    infos.setdefault(ch.topic, _channel_topic(ch, mf.schemas))
                fin[p] = mf.finalised
                records = mf.rosbag2_records
                if mf.problem:
                    self.problems.append(mf.problem)
            parsed, d = _merge_rosbag2_records(records, p)
            distro = d or distro
            if parsed is not None:
                version = parsed['version']
        topics = [i._replace(message_count=counts.get(n, 0)) for n, i in infos.items()]
        return {'files': rel, 'bag_size': size, 'storage_id': 'mcap', 'ros_distro': distro,
                'duration_ns': (end - start) if total else 0, 'start_ns': start or 0,
                'message_count': total, 'topics': topics, 'finalised': fin,
                'version': version, 'problems': self.problems, 'source': source}


def _reorder(msgs: Iterator[BagMessage], window_ns: int) -> Iterator[BagMessage]:
    """Sort by log_time, holding messages until they are `window_ns` older than the newest."""
    heap: list = []
    newest = None
    n = 0
    for m in msgs:
        n += 1
        heapq.heappush(heap, (m.log_time, n, m))
        if newest is None or m.log_time > newest:
            newest = m.log_time
        limit = newest - window_ns
        while heap and heap[0][0] <= limit:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def open_bag(path: str) -> Bag:
    """Open a bag directory (with or without metadata.yaml), a bare .mcap, or a metadata.yaml."""
    if not path:
        raise BagError('no bag given')
    p = os.path.abspath(path)
    if not os.path.exists(p):
        raise BagError(f'bag not found: {path} does not exist')
    if os.path.isfile(p) and os.path.basename(p) == 'metadata.yaml':
        p = os.path.dirname(p)
    if os.path.isfile(p):
        _check_magic(p)
        return Bag(path, [p], None, os.path.dirname(p))
    meta_path = os.path.join(p, 'metadata.yaml')
    metadata = None
    if os.path.isfile(meta_path):
        try:
            with open(meta_path, encoding='utf-8') as f:
                metadata = md.parse_metadata(f.read(), source=meta_path)
        except md.MetadataError as e:
            raise BagError(str(e)) from None
        except (OSError, UnicodeDecodeError) as e:
            raise BagError(f'cannot read {meta_path}: {e}') from None
        if metadata['storage_identifier'] not in ('mcap', ''):
            raise BagError(f'{meta_path}: storage {metadata["storage_identifier"]!r} is not '
                           f'supported (only mcap)')
        files = []
        for rel in metadata['relative_file_paths']:
            fp = os.path.join(p, os.path.basename(rel))
            if not os.path.isfile(fp):
                raise BagError(f'{meta_path} lists {rel}, which is missing')
            files.append(fp)
        if metadata['compression_mode'] and metadata['compression_mode'].lower() != 'none':
            raise BagError(f'{meta_path}: compression mode {metadata["compression_mode"]!r} '
                           f'is not supported (MCAP chunk compression is)')
    else:
        files = sorted(glob.glob(os.path.join(glob.escape(p), '*.mcap')), key=_file_index)
        if not files:
            raise BagError(f'{path} is not a bag: no metadata.yaml and no .mcap file in it')
    for fp in files:
        _check_magic(fp)
    return Bag(path, files, metadata, p)

