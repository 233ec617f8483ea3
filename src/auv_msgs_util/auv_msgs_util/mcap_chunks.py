"""An ``mcap.writer.Writer`` whose ``add_message`` costs a few Python operations.

The stock ``Writer.add_message`` (mcap 1.6) builds a ``Message`` record object and writes its
six fields through six calls, with a seek back to patch the record length: about 30 Python
calls per message, the largest part of a recorder's per-message cost. :class:`FastWriter`
writes the same bytes with one ``struct.pack`` and keeps the same chunk, message-index and
statistics bookkeeping, so the files are byte-for-byte those of the stock writer
(``tests/test_bag_writer_fast.py``); everything else (chunks, compression, summary) is the
stock writer's. :class:`BackgroundSync` fsyncs the bag on a thread of its own. No rclpy.
"""

from __future__ import annotations

import os
import struct
import threading
from typing import Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import Writer

from auv_msgs_util.mcap_compat import (finalize_chunk, record_buffer, writer_chunk_builder,
                                       writer_chunk_size, writer_statistics)

__all__ = ['BackgroundSync', 'FastWriter', 'MESSAGE_PREFIX']

#: opcode, record length, channel id, sequence, log time, publish time (the Message record
#: of the MCAP spec up to its data)
MESSAGE_PREFIX = struct.Struct('<BQHIQQ')
_FIELDS = MESSAGE_PREFIX.size - 9     # record length without the data
_MESSAGE = int(Opcode.MESSAGE)


class FastWriter(Writer):
    """``mcap.writer.Writer`` (chunked) with a short ``add_message`` (see module docstring).

    The stock writer's private state is reached through :mod:`auv_msgs_util.mcap_compat`
    (mcap 1.6 as pinned in ``constraints.txt``); the byte-identity test fails if a new mcap
    version changes it.
    """

    def __init__(self, output: Any, **kwargs: Any) -> None:
        super().__init__(output, **kwargs)
        self._stats: Any = writer_statistics(self)
        self._chunk: Any = writer_chunk_builder(self)
        self._chunk_limit = writer_chunk_size(self)
        if self._chunk is None:
            raise ValueError('FastWriter needs chunking (use_chunking=True)')
        self._pack = MESSAGE_PREFIX.pack

    def _count(self, channel_id: int, log_time: int, count: int) -> None:
        # the file's statistics: its time span and message counts
        stats = self._stats
        if stats.message_count == 0 or log_time < stats.message_start_time:
            stats.message_start_time = log_time
        if log_time > stats.message_end_time:
            stats.message_end_time = log_time
        stats.channel_message_counts[channel_id] += count
        stats.message_count += count

    def _chunk_records(self, channel_id: int, log_time: int) -> tuple[Any, list[Any]]:
        # the current chunk (its time span widened to log_time) and its index of channel_id
        chunk = self._chunk
        if chunk.num_messages == 0 or log_time < chunk.message_start_time:
            chunk.message_start_time = log_time
        if log_time > chunk.message_end_time:
            chunk.message_end_time = log_time
        index = chunk.message_indices.get(channel_id)
        if index is None:
            index = chunk.message_indices[channel_id] = MessageIndex(channel_id=channel_id,
                                                                     records=[])
        return chunk, index.records

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """Append one message to the current chunk (as ``Writer.add_message``)."""
        self._count(channel_id, log_time, 1)
        chunk, records = self._chunk_records(channel_id, log_time)
        buffer = record_buffer(chunk.record_writer)
        offset = buffer.tell()
        records.append((log_time, offset))
        chunk.num_messages += 1
        buffer.write(self._pack(_MESSAGE, _FIELDS + len(data), channel_id, sequence,
                                log_time, publish_time))
        buffer.write(data)
        if offset + MESSAGE_PREFIX.size + len(data) > self._chunk_limit:
            finalize_chunk(self)

    def add_messages(self, channel_id: int, log_time: int,
                     messages: list[tuple[bytes, int]]) -> None:
        """Append ``messages`` (data, publish time) of one channel, all logged at
        ``log_time``: the records and statistics of one :meth:`add_message` each in turn,
        with the bookkeeping shared by equal log times done once per chunk."""
        if not messages:
            return
        self._count(channel_id, log_time, len(messages))
        pack, limit = self._pack, self._chunk_limit
        pending = messages
        while pending:
            chunk, records = self._chunk_records(channel_id, log_time)
            buffer = record_buffer(chunk.record_writer)
            write, tell = buffer.write, buffer.tell
            done = 0
            for data, publish_time in pending:
                offset = tell()
                records.append((log_time, offset))
                chunk.num_messages += 1
                write(pack(_MESSAGE, _FIELDS + len(data), channel_id, 0, log_time,
                           publish_time))
                write(data)
                done += 1
                if offset + MESSAGE_PREFIX.size + len(data) > limit:
                    finalize_chunk(self)     # a new chunk (and buffer) for the rest
                    break
            pending = pending[done:]


class BackgroundSync:
    """``os.fsync`` of one file descriptor on a thread of its own.

    ``os.fsync`` releases the GIL, so a recorder's flush no longer waits for the disk (1-10 ms
    a flush, 60 flushes in the 60 s default run at 1 s of sim time each): the writer hands
    the data to the OS (which a SIGKILL of the process cannot lose) and :meth:`request` s the
    fsync. Requests made while one is running coalesce into one more fsync. An fsync error is
    kept in :attr:`error` for the writer to raise on its next flush or close.
    """

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._cond = threading.Condition()
        self._wanted = False
        self._stopping = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name='bag-fsync', daemon=True)
        self._thread.start()

    def request(self) -> None:
        """Ask for an fsync of everything written to the descriptor so far."""
        with self._cond:
            self._wanted = True
            self._cond.notify()

    def stop(self) -> None:
        """Finish a requested fsync and end the thread (idempotent); then the descriptor may
        be closed."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join()

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._wanted and not self._stopping:
                    self._cond.wait()
                if not self._wanted:
                    return
                self._wanted = False
            try:
                os.fsync(self._fd)
            except OSError as exc:
                self.error = self.error or exc
