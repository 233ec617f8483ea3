"""rosbag2 (Jazzy, metadata v9) MCAP bag writer and ``metadata.yaml``.

Writes exactly what ``ros2 bag record -s mcap`` writes on Jazzy: a bag folder with
``metadata.yaml`` (BagMetadata version 9) and ``<name>_0.mcap`` (profile ``ros2``,
``ros2msg`` schemas with dependent definitions, ``cdr`` messages, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, a ``rosbag2`` Metadata record, a Statistics
record, zstd chunks). All times are integer nanoseconds; durations given as floats are seconds.
"""

from __future__ import annotations

import errno
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer

from auv_msgs_util.bag_common import BagError, one_line
from auv_msgs_util.bag_folder import (BAG_FILE_NAMES, METADATA_VERSION, RESERVE_NAME,
                                      ROS_DISTRO, bag_metadata_dict, prepare_bag_dir,
                                      write_metadata_yaml, yaml_dump)
from auv_msgs_util.bag_msgdefs import message_definition, split_type_name
from auv_msgs_util.mcap_chunks import BackgroundSync, FastWriter
from auv_msgs_util.mcap_finish import finish_prefix

__all__ = ['BAG_FILE_NAMES', 'FLUSH_BYTES', 'FLUSH_LOG_PERIOD_S', 'METADATA_VERSION',
           'RESERVE_BYTES', 'RESERVE_NAME', 'ROS_DISTRO', 'Rosbag2Writer', 'bag_metadata_dict',
           'prepare_bag_dir', 'write_metadata_yaml', 'yaml_dump']


#: Default flush bounds of :class:`Rosbag2Writer`: data reaches the disk before the unflushed
#: messages span 1 s of log (e.g. simulated) time or 1 MiB of message data (or 1 s of wall
#: time, ``flush_period_s``), whichever comes first.
FLUSH_LOG_PERIOD_S = 1.0
FLUSH_BYTES = 1024 * 1024
#: Free space [B] a writer holds in ``<bag>/.space_reserve`` while recording; a full disk
#: releases it to complete the kept prefix in place (summary, metadata.yaml).
RESERVE_BYTES = 64 * 1024


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------

@dataclass
class _Topic:
    name: str
    type_name: str
    qos_yaml: str
    type_hash: str
    channel_id: int
    count: int = 0
    durable_count: int = 0


class Rosbag2Writer:
    """Write a rosbag2 (Jazzy, metadata v9) MCAP bag folder.

    Parameters
    ----------
    bag_dir
        Bag folder to create; it must not exist or be empty.
    name
        Base file name; the data file is ``<name>_0.mcap``. Defaults to the folder name.
    compression
        ``'zstd'`` (default), ``'lz4'`` or ``'none'`` chunk compression.
    chunk_size
        Uncompressed chunk size in bytes that closes a chunk.
    flush_period_s
        Data reaches the disk (chunk closed, file flushed to the OS, then fsynced on a
        thread of its own, :class:`~auv_msgs_util.mcap_chunks.BackgroundSync`) at least
        this often while :meth:`write` or :meth:`maybe_flush` is being called [s of wall
        time].
    flush_log_period_s
        ... and before the unflushed messages span this much log time [s of message time]
        (``None``: no such bound). Bounds the loss of a crash or a full disk in message
        (e.g. simulated) time, whatever the recording speed.
    flush_bytes
        ... and before the unflushed message data exceeds this many bytes [B] (``None``:
        no such bound).
    overwrite
        Replace an existing bag in ``bag_dir`` (see :func:`prepare_bag_dir`).
    reserve_bytes
        Disk space held back while recording [B] (see :data:`RESERVE_BYTES`); 0: none.
    file_name
        Data file name in ``bag_dir`` (default ``<name>_0.mcap``).
    exist_ok
        Write into an existing folder without :func:`prepare_bag_dir` (e.g. a repair's
        temporary file beside the bag).
    listed_name
        File name recorded in the metadata (default ``file_name``), e.g. the name a repaired
        file will have once it replaces the original.
    stock_mcap
        Append messages through ``mcap.writer.Writer.add_message`` (the path before
        :class:`~auv_msgs_util.mcap_chunks.FastWriter`, same bytes, about 3x the Python
        work per message) and fsync in the calling thread: the path before, for benchmarks.

    Raises
    ------
    BagError
        If the folder cannot be created or written (one-line reason).

    Notes
    -----
    A writer killed with SIGKILL, or stopped by a full disk, leaves every message up to its
    last flush readable; the messages after it span less than ``flush_log_period_s`` of log
    time, less than ``flush_bytes`` of message data and less than ``flush_period_s`` of wall
    time. :func:`repair_bag` turns such a prefix back into a complete bag.
    """

    def __init__(self, bag_dir: str | os.PathLike[str], *, name: str | None = None,
                 compression: str = 'zstd', chunk_size: int = 1024 * 1024,
                 flush_period_s: float = 1.0,
                 flush_log_period_s: float | None = FLUSH_LOG_PERIOD_S,
                 flush_bytes: int | None = FLUSH_BYTES, overwrite: bool = False,
                 reserve_bytes: int = RESERVE_BYTES,
                 file_name: str | None = None, exist_ok: bool = False,
                 listed_name: str | None = None, stock_mcap: bool = False) -> None:
        self.bag_dir = Path(bag_dir)
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}.get(compression)
        if comp is None:
            raise BagError(f"unknown compression {compression!r} (use 'zstd', 'lz4' or 'none')")
        if not flush_period_s > 0:
            raise BagError(f'flush_period_s must be > 0, got {flush_period_s}')
        if flush_log_period_s is not None and not flush_log_period_s > 0:
            raise BagError(f'flush_log_period_s must be > 0 or None, got {flush_log_period_s}')
        if flush_bytes is not None and not flush_bytes > 0:
            raise BagError(f'flush_bytes must be > 0 or None, got {flush_bytes}')
        base = name if name else (self.bag_dir.resolve().name or 'rosbag2')
        self.file_name = file_name or f'{base}_0.mcap'
        self._relative_name = listed_name or self.file_name
        self.mcap_path = self.bag_dir / self.file_name
        self.flush_period_s = float(flush_period_s)
        self._flush_log_ns = (None if flush_log_period_s is None
                              else max(1, int(round(flush_log_period_s * 1e9))))
        self._flush_bytes = None if flush_bytes is None else int(flush_bytes)
        self._pending_first_ns: int | None = None   # log time of the first unflushed message
        self._last_batch_ns: int | None = None      # log time of the last write_batches call
        self._pending_bytes = 0                      # message bytes since the last flush
        self._offered = 0                            # write() calls for a known topic
        self._failed_at_ns: int | None = None
        self._schema_records: list[Schema] = []
        self._channel_records: list[Channel] = []
        self._reserve = self.bag_dir / RESERVE_NAME if reserve_bytes > 0 else None
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._durable_start_end: tuple[int | None, int | None] = (None, None)
        self._closed = False
        self._error: BagError | None = None
        self._durable_offset = 0
        self._fsync: BackgroundSync | None = None
        try:
            if exist_ok:
                self.bag_dir.mkdir(parents=True, exist_ok=True)
            else:
                prepare_bag_dir(self.bag_dir, overwrite=overwrite)
                self.bag_dir.mkdir(parents=True, exist_ok=True)
            self._file = self._open_stream(self.mcap_path)
        except BagError:
            raise
        except OSError as exc:
            raise BagError(f'cannot create bag {self.mcap_path}: {one_line(exc)}') from None
        self._writer = (Writer if stock_mcap else FastWriter)(
            self._file, chunk_size=int(chunk_size), compression=comp, enable_data_crcs=True)
        self._compression = {CompressionType.ZSTD: 'zstd', CompressionType.LZ4: 'lz4'}.get(
            comp, '')
        try:
            self._writer.start(profile='ros2', library='auv_msgs_util rosbag2_mcap')
            self._sync()
            if self._reserve is not None:
                with open(self._reserve, 'wb') as fh:
                    fh.write(bytes(int(reserve_bytes)))   # real blocks, not a sparse file
                    fh.flush()
                    os.fsync(fh.fileno())
        except OSError as exc:
            self._file.close()
            self._release_reserve()
            raise BagError(f'cannot write bag {self.mcap_path}: {one_line(exc)}') from None
        if not stock_mcap:   # flushes fsync off this thread
            self._fsync = BackgroundSync(self._file.fileno())
        self._last_flush = time.monotonic()

    # -- hooks ---------------------------------------------------------------------------
    def _open_stream(self, path: Path) -> Any:
        """Open the data file (overridable, e.g. to inject I/O faults in tests)."""
        return open(path, 'xb' if not path.exists() else 'wb')

    # -- context manager -----------------------------------------------------------------
    def __enter__(self) -> Rosbag2Writer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- API -----------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type name of the registered topics."""
        return {t.name: t.type_name for t in self._topics.values()}

    def message_counts(self) -> dict[str, int]:
        """Messages accepted so far per topic."""
        return {t.name: t.count for t in self._topics.values()}

    @property
    def error(self) -> BagError | None:
        """The I/O error that stopped this writer, if any."""
        return self._error

    @property
    def messages_offered(self) -> int:
        """Messages passed to :meth:`write` (the bag holds all of them unless it failed)."""
        return self._offered

    @property
    def messages_kept(self) -> int:
        """Messages the bag holds (after a failure: those up to the last durable flush)."""
        if self._error is not None:
            return sum(t.durable_count for t in self._topics.values())
        return sum(t.count for t in self._topics.values())

    def add_topic(self, topic: str, type_name: str, schema_text: str | None = None,
                  qos_profiles_yaml: str = '', type_hash: str = '') -> int:
        """Register a topic (idempotent) and return its MCAP channel id.

        Parameters
        ----------
        topic
            Fully qualified topic name, e.g. ``/sonar/range``.
        type_name
            ``pkg/msg/Type``.
        schema_text
            ``ros2msg`` definition; built with :func:`message_definition` when ``None``.
        qos_profiles_yaml
            ``offered_qos_profiles`` text, see :func:`qos_profile_to_yaml`.
        type_hash
            ``RIHS01_<hex>`` type hash, stored as ``topic_type_hash``.
        """
        with self._lock:
            self._check_open()
            existing = self._topics.get(topic)
            if existing is not None:
                return existing.channel_id
            split_type_name(type_name)
            if type_name not in self._schemas:
                if schema_text is None:
                    schema_text = message_definition(type_name)
                data = schema_text.encode('utf-8')
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding='ros2msg', data=data)
                self._schema_records.append(Schema(id=self._schemas[type_name], name=type_name,
                                                   encoding='ros2msg', data=data))
            metadata = {'offered_qos_profiles': qos_profiles_yaml or '',
                        'topic_type_hash': type_hash or ''}
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
                metadata=metadata)
            self._channel_records.append(Channel(
                id=channel_id, topic=topic, message_encoding='cdr',
                schema_id=self._schemas[type_name], metadata=metadata))
            self._topics[topic] = _Topic(topic, type_name, qos_profiles_yaml or '',
                                         type_hash or '', channel_id)
            return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one CDR-serialized message.

        Parameters
        ----------
        topic
            A topic registered with :meth:`add_topic`.
        data
            CDR bytes (``rclpy.serialization.serialize_message`` or a raw subscription).
        log_time_ns
            Receive time [ns].
        publish_time_ns
            Send time [ns]; defaults to ``log_time_ns``.
        sequence
            Optional publisher sequence number.

        Raises
        ------
        BagError
            Unknown topic, writer closed, or an I/O error (e.g. disk full) that stopped it.
        """
        log_ns = int(log_time_ns)
        with self._lock:
            if self._closed or self._error is not None:
                self._check_open()
            info = self._topics.get(topic)
            if info is None:
                raise BagError(f'topic {topic!r} was not added to the bag before writing')
            self._offered += 1
            try:
                self._writer.add_message(
                    info.channel_id, log_ns, data,
                    log_ns if publish_time_ns is None else int(publish_time_ns),
                    sequence & 0xFFFFFFFF)
            except OSError as exc:
                self._failed_at_ns = log_ns
                self._fail(exc)
            info.count += 1
            self._written_locked(log_ns, len(data))

    def write_many(self, topic: str, messages: list[tuple[bytes, int]],
                   log_time_ns: int) -> None:
        """Append ``messages`` (CDR bytes, publish time [ns]) of one topic, all logged at
        ``log_time_ns`` (:meth:`write_batches` of one topic)."""
        self.write_batches([(topic, messages)], log_time_ns)

    def write_batches(self, batches: list[tuple[str, list[tuple[bytes, int]]]],
                      log_time_ns: int) -> None:
        """Append each topic's messages (CDR bytes, publish time [ns]; None = the log time) in
        turn, all logged at ``log_time_ns``: the records and statistics of one :meth:`write`
        each, under one lock; the flush bounds are checked once after them, the log-time bound
        one batch ahead (at the log-time step since the last batch), so that the unflushed
        messages span less than the bound, as when each message is written alone.

        Raises
        ------
        BagError
            As :meth:`write` (unknown topic, writer closed, or an I/O error that stopped it);
            the topics before an unknown one are written.
        """
        log_ns = int(log_time_ns)
        with self._lock:
            if self._closed or self._error is not None:
                self._check_open()
            add_messages = getattr(self._writer, 'add_messages', None)
            written = size = 0
            for topic, messages in batches:
                if not messages:
                    continue
                info = self._topics.get(topic)
                if info is None:
                    raise BagError(f'topic {topic!r} was not added to the bag before writing')
                n = len(messages)
                self._offered += n
                batch = [(data, log_ns if publish_ns is None else publish_ns)
                         for data, publish_ns in messages]
                try:
                    if add_messages is not None:
                        add_messages(info.channel_id, log_ns, batch)
                    else:                       # the stock mcap writer (stock_mcap)
                        for data, publish_ns in batch:
                            self._writer.add_message(info.channel_id, log_ns, data,
                                                     publish_ns, 0)
                except OSError as exc:
                    self._failed_at_ns = log_ns
                    self._fail(exc)
                info.count += n
                written += n
                for data, _ in batch:
                    size += len(data)
            if not written:
                return
            # the log-time bound as if each message were written alone: a batch's messages
            # flush with the batch, so the next batch (one cadence later) would already be
            # past the bound: flush now, the unflushed messages span less than the bound
            ahead = (log_ns - self._last_batch_ns
                     if self._last_batch_ns is not None and log_ns > self._last_batch_ns else 0)
            self._last_batch_ns = log_ns
            self._written_locked(log_ns, size, ahead)

    def _written_locked(self, log_ns: int, size: int, ahead: int = 0) -> None:
        # after messages of ``size`` bytes logged at ``log_ns`` (lock held): the bag's time
        # span, the unflushed messages, and a flush when a bound is reached (the log-time
        # bound ``ahead`` [ns] early)
        if self._start_ns is None or self._end_ns is None:
            self._start_ns = self._end_ns = log_ns
        elif log_ns > self._end_ns:
            self._end_ns = log_ns
        elif log_ns < self._start_ns:
            self._start_ns = log_ns
        first = self._pending_first_ns
        if first is None:
            first = self._pending_first_ns = log_ns
        self._pending_bytes += size
        if (time.monotonic() - self._last_flush >= self.flush_period_s
                or (self._flush_log_ns is not None
                    and log_ns + ahead - first >= self._flush_log_ns)
                or (self._flush_bytes is not None
                    and self._pending_bytes >= self._flush_bytes)):
            self._failed_at_ns = log_ns
            self._flush_locked()

    def maybe_flush(self) -> None:
        """Flush if ``flush_period_s`` elapsed since the last flush (call from a timer)."""
        with self._lock:
            if self._closed or self._error is not None:
                return
            if time.monotonic() - self._last_flush >= self.flush_period_s:
                self._flush_locked()

    def flush(self) -> None:
        """Close the current chunk, flush and fsync the data file."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Finish the MCAP (summary, statistics, rosbag2 metadata) and write metadata.yaml.

        Idempotent. After an I/O failure it keeps the durable prefix and re-raises nothing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._error is not None:
                self._close_after_failure()
                return
            try:
                meta = self._bag_metadata()
                self._writer.add_metadata(
                    'rosbag2', {'serialized_metadata': yaml_dump(meta)})
                self._writer.finish()
                self._stop_fsync()
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
                write_metadata_yaml(self.bag_dir, meta)
                self._release_reserve()
            except OSError as exc:
                self._error = BagError(
                    f'I/O error finishing bag {self.mcap_path}: {one_line(exc)}')
                self._close_after_failure()
                raise self._error from None

    def abort(self) -> None:
        """Close the data file without finishing it (best effort; the caller discards it)."""
        with self._lock:
            self._closed = True
            self._release_reserve()
            self._stop_fsync()
            try:
                self._file.close()
            except OSError:
                pass

    # -- internals -----------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise BagError(f'bag {self.mcap_path} is already closed')

    def _stop_fsync(self) -> None:
        if self._fsync is not None:
            self._fsync.stop()
            self._fsync = None

    def _sync(self) -> None:
        self._file.flush()    # in the OS from here on: a killed process loses none of it
        if self._fsync is None:
            os.fsync(self._file.fileno())
        else:
            if self._fsync.error is not None:
                raise self._fsync.error
            self._fsync.request()
        self._durable_offset = self._file.tell()
        for t in self._topics.values():
            t.durable_count = t.count
        self._durable_start_end = (self._start_ns, self._end_ns)

    def _flush_locked(self) -> None:
        try:
            self._writer.flush()
            self._sync()
        except OSError as exc:
            if self._failed_at_ns is None:
                self._failed_at_ns = self._end_ns
            self._fail(exc)
        self._last_flush = time.monotonic()
        self._pending_first_ns = None
        self._pending_bytes = 0
        self._failed_at_ns = None

    def _fail(self, exc: OSError) -> None:
        what = 'disk full (ENOSPC)' if exc.errno == errno.ENOSPC else 'I/O error'
        kept = sum(t.durable_count for t in self._topics.values())
        start, durable_end = self._durable_start_end
        start = self._start_ns if start is None else start
        origin = start if start is not None else self._failed_at_ns
        stopped = '' if self._failed_at_ns is None or origin is None else \
            f' at {(self._failed_at_ns - origin) * 1e-9:.3f} s of log time (from the first ' \
            'message)'
        span = '' if durable_end is None or start is None else \
            f', those up to {(durable_end - start) * 1e-9:.3f} s'
        self._error = BagError(
            f'{what} writing {self.mcap_path}: {one_line(exc)}; recording stopped{stopped}; '
            f'the bag keeps {kept} of the {self._offered} messages written{span}')
        raise self._error from None

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            try:
                self._reserve.unlink(missing_ok=True)
            except OSError:
                pass

    def _close_after_failure(self) -> None:
        """Cut the file back to the last durable flush and complete it in place (summary,
        metadata.yaml) with the space of the reserve; if that fails, leave the prefix for
        :func:`repair_bag`."""
        self._stop_fsync()
        self._release_reserve()
        try:
            self._file.truncate(self._durable_offset)
        except (OSError, ValueError):
            pass
        try:
            self._file.close()
        except (OSError, ValueError):
            pass
        try:
            fd = os.open(self.mcap_path, os.O_WRONLY)
            try:
                os.ftruncate(fd, self._durable_offset)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass
        for t in self._topics.values():
            t.count = t.durable_count
        self._start_ns, self._end_ns = self._durable_start_end
        meta = self._bag_metadata()
        try:
            finish_prefix(self.mcap_path, self._durable_offset, schemas=self._schema_records,
                          channels=self._channel_records,
                          channel_counts={t.channel_id: t.count
                                          for t in self._topics.values()},
                          start_ns=self._start_ns or 0, end_ns=self._end_ns or 0,
                          metadata={'rosbag2': {'serialized_metadata': yaml_dump(meta)}})
            write_metadata_yaml(self.bag_dir, meta)
            note = 'the kept prefix was completed in place'
        except OSError as exc:
            note = (f'completing the kept prefix failed ({one_line(exc)}): free space, then '
                    f'run auv-servo bag repair {self.bag_dir}')
        if self._error is not None:
            self._error = BagError(f'{self._error}; {note}')

    def _bag_metadata(self) -> dict[str, Any]:
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        total = sum(t.count for t in self._topics.values())
        return bag_metadata_dict(
            topics=[(t.name, t.type_name, t.qos_yaml, t.type_hash, t.count)
                    for t in self._topics.values()],
            start_ns=start, duration_ns=duration, message_count=total,
            file_name=self._relative_name, compression=self._compression)
