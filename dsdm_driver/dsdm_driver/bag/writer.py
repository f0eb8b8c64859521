"""BagWriter: a rosbag2 (Jazzy) bag directory of MCAP files, written with the `mcap` package.

Layout: `<dir>/<name>_<i>.mcap` (name = basename of dir) and, on close, `<dir>/metadata.yaml`
(version 9). Each MCAP file: profile `ros2`; one Schema per type (`pkg/msg/Type`, ros2msg text
from `schema.message_definition`); one Channel per topic (message_encoding `cdr`, metadata
`offered_qos_profiles` (YAML string) and `topic_type_hash`); Messages with log_time = receive time
and publish_time = send time [ns since epoch]; uncompressed chunks with message indexes, a
summary (schemas, channels, statistics, chunk and metadata indexes) and, before the summary, the
`rosbag2` Metadata record {serialized_metadata: <bag metadata YAML>} as rosbag2's
update_metadata() writes it.

Crash safety: chunks go to the kernel as soon as they are complete (the file stream does not
buffer), and `maybe_flush()` closes the open chunk at least every `flush_interval` seconds, so
after SIGKILL the file is readable up to its last whole chunk (at most one interval is lost).
Split: a new file starts before a message that would take the current one past `max_bytes`
(counting an estimate of its summary; a file always gets at least max_bytes/2 of data) or past
`max_duration_ns` of messages (0 = no limit), like rosbag2's --max-bag-size / --max-bag-duration.
No rclpy import here.
"""
from __future__ import annotations

import os
import time

from mcap.writer import CompressionType, IndexType, Writer

from . import metadata as md
from . import schema as sc

DEFAULT_CHUNK_SIZE = 768 * 1024   # mcap C++ default, used by rosbag2
_MESSAGE_OVERHEAD = 1 + 8 + 2 + 4 + 8 + 8   # opcode, length, channel, sequence, two times
LIBRARY = 'dsdm_driver.bag (mcap-python)'


class BagWriteError(Exception):
    """The bag cannot be created or written."""


class _DirectFile:
    """Unbuffered binary sink: every write() goes to the kernel at once (survives SIGKILL)."""

    def __init__(self, path: str):
        self.fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self.pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
            self.pos += n
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class _Topic:
    __slots__ = ('name', 'type', 'qos', 'hash', 'encoding', 'text', 'count', 'channel_id')

    def __init__(self, name, type_name, qos, type_hash, encoding, text):
        self.name, self.type, self.qos, self.hash = name, type_name, qos, type_hash
        self.encoding, self.text = encoding, text
        self.count = 0
        self.channel_id = 0


class BagWriter:
    """Write one bag directory; `add_topic` then `write` many times, then `close`."""

    def __init__(self, uri: str, max_bytes: int = 0, max_duration_ns: int = 0,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, flush_interval: float = 1.0,
                 compression: str = 'none', custom_data: dict | None = None):
        self.uri = os.path.abspath(uri)
        self.name = os.path.basename(self.uri.rstrip('/'))
        if os.path.exists(self.uri):
            raise BagWriteError(f'output folder {self.uri} already exists; choose another -o')
        try:
            os.makedirs(self.uri)
        except OSError as e:
            raise BagWriteError(f'cannot create {self.uri}: {e.strerror}') from None
        self.max_bytes = int(max_bytes)
        self.max_duration_ns = int(max_duration_ns)
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.compression = {'none': CompressionType.NONE, 'zstd': CompressionType.ZSTD,
                            'lz4': CompressionType.LZ4}[compression]
        self.custom_data = custom_data
        self.topics: dict[str, _Topic] = {}
        self.files: list[dict] = []       # closed files: metadata.file_info dicts
        self.closed = False
        self._index = -1
        self._open_next()

    # ---- files ----------------------------------------------------------------------------
    def _open_next(self) -> None:
        self._index += 1
        self.relative_path = f'{self.name}_{self._index}.mcap'
        self.path = os.path.join(self.uri, self.relative_path)
        try:
            self._sink = _DirectFile(self.path)
        except OSError as e:
            raise BagWriteError(f'cannot create {self.path}: {e.strerror}') from None
        self._mcap = Writer(self._sink, chunk_size=self.chunk_size,
                            compression=self.compression, index_types=IndexType.ALL,
                            repeat_channels=True, repeat_schemas=True, use_chunking=True,
                            use_statistics=True, use_summary_offsets=True, enable_crcs=True)
        self._mcap.start(profile='ros2', library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._summary_fixed = 400      # statistics, offsets, footer, metadata index (estimate)
        self._file_count = 0
        self._file_start = 0
        self._file_end = 0
        self._pending = 0          # bytes added since the sink last grew (open chunk)
        self._sink_pos = self._sink.tell()
        self._last_flush = time.monotonic()
        for t in self.topics.values():
            self._register(t)

    def _register(self, t: _Topic) -> None:
        sid = self._schemas.get(t.type)
        if sid is None:
            data = t.text.encode('utf-8')
            sid = self._mcap.register_schema(t.type, t.encoding, data)
            self._schemas[t.type] = sid
            self._summary_fixed += len(data) + len(t.type) + len(t.encoding) + 20
        meta = {'offered_qos_profiles': md.channel_qos_string(t.qos), 'topic_type_hash': t.hash}
        t.channel_id = self._mcap.register_channel(t.name, 'cdr', sid, meta)
        self._summary_fixed += len(t.name) + sum(len(k) + len(v) + 8 for k, v in meta.items()) \
            + 40

    def _close_file(self) -> None:
        info = md.file_info(self.relative_path, self._file_start, self._file_end,
                            self._file_count)
        self.files.append(info)
        # rosbag2 writes the bag metadata known so far into each file before closing it
        self._mcap.add_metadata('rosbag2', {
            'serialized_metadata': md.serialized_metadata(self._bag_metadata())})
        self._mcap.finish()
        self._sink.close()

    # ---- API ------------------------------------------------------------------------------
    def add_topic(self, name: str, type_name: str, offered_qos: list[dict] | None = None,
                  type_hash: str | None = None) -> str:
        """Create a topic (idempotent). The schema text and (by default) the hash come from the
        installed definitions; returns the topic name to pass to write()."""
        if name in self.topics:
            return name
        type_name = sc.full_type_name(type_name)
        encoding, text = sc.message_definition(type_name)
        t = _Topic(name, type_name, [md.normalize_qos(q) for q in offered_qos or []],
                   type_hash if type_hash else sc.type_hash(type_name), encoding, text)
        self.topics[name] = t
        self._register(t)
        return name

    def write(self, topic: str, data: bytes, log_time: int, publish_time: int,
              sequence: int = 0) -> None:
        t = self.topics[topic]
        if self._file_count and self._should_split(log_time, len(data)):
            self._close_file()
            self._open_next()
        if self._file_count == 0:
            self._file_start = self._file_end = log_time
        elif log_time < self._file_start:
            self._file_start = log_time
        if log_time > self._file_end:
            self._file_end = log_time
        self._mcap.add_message(t.channel_id, log_time, data, publish_time, sequence)
        self._file_count += 1
        t.count += 1
        pos = self._sink.tell()
        if pos != self._sink_pos:
            self._sink_pos = pos
            self._pending = 0
        else:
            self._pending += len(data) + _MESSAGE_OVERHEAD

    def _should_split(self, log_time: int, size: int) -> bool:
        if self.max_bytes and self.size_of_current_file + size + _MESSAGE_OVERHEAD \
                > self.max_bytes:
            # a file holds at least half the limit in data, even when the per-file overhead
            # (schemas and channels twice, summary) is large against a tiny limit
            return self._sink.tell() + self._pending >= self.max_bytes // 2
        return bool(self.max_duration_ns and log_time - self._file_start >= self.max_duration_ns)

    def maybe_flush(self, now: float | None = None) -> bool:
        """Close the open chunk when flush_interval has passed; True when it did."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush < self.flush_interval:
            return False
        self.flush()
        self._last_flush = now
        return True

    def flush(self) -> None:
        self._mcap.flush()
        self._sink_pos = self._sink.tell()
        self._pending = 0

    @property
    def size_of_current_file(self) -> int:
        """Bytes the current file would have if closed now: data written, the open chunk, and
        an estimate of the summary (schemas and channels repeated, one index per chunk)."""
        data = self._sink.tell() + self._pending
        chunks = data // self.chunk_size + 1
        rosbag2_record = 1500 + 800 * len(self.topics) + 150 * len(self.files)
        return data + self._summary_fixed + chunks * (80 + 10 * len(self.topics)) \
            + rosbag2_record

    @property
    def bytes_total(self) -> int:
        done = sum(os.path.getsize(os.path.join(self.uri, f['path'])) for f in self.files)
        return done if self.closed else done + self.size_of_current_file

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def _bag_metadata(self) -> dict:
        files = list(self.files)
        if not self.closed and (not files or files[-1]['path'] != self.relative_path):
            files.append(md.file_info(self.relative_path, self._file_start, self._file_end,
                                      self._file_count))
        topics = [{'name': t.name, 'type': t.type, 'serialization_format': 'cdr',
                   'offered_qos_profiles': t.qos, 'type_description_hash': t.hash,
                   'message_count': t.count} for t in self.topics.values()]
        return md.bag_metadata(topics, files, custom_data=self.custom_data)

    def close(self) -> dict:
        """Finish the open file and write metadata.yaml; returns the bag metadata mapping."""
        if self.closed:
            return self._final
        self._close_file()
        self.closed = True
        self._final = self._bag_metadata()
        tmp = os.path.join(self.uri, '.metadata.yaml.tmp')
        with open(tmp, 'w', encoding='utf-8') as f:
            f.write(md.dump_metadata_file(self._final))
        os.replace(tmp, os.path.join(self.uri, 'metadata.yaml'))
        return self._final

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
