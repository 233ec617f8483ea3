"""The one MCAP parser of the project: a validating record scanner (strict or tolerant).

``strict``: every inconsistency raises :class:`~auv_msgs_util.bag_common.BagError`, the
summary must be present and all CRCs must match; what ``auv-servo bag repair`` can recover
from raises :class:`RepairableBagError`. Tolerant (for repair): a chunk that does not
decompress or fails its CRC is skipped whole, a damaged or cut record makes the scan resume
at the next intact chunk (fields adding up, CRC matching); each skip is noted in
:attr:`McapScan.skipped` with the chunks it lost (from the message indexes after a skipped
chunk, or the summary's chunk index). What only the strict mode rejects is noted in
:attr:`McapScan.strict_problem`, so one tolerant pass tells whether the strict reader would
accept the file. :func:`iter_scan` yields after every chunk, so a reader
can stream messages with memory bounded by a chunk; :func:`read_summary` reads only the
summary section at the end of a file.
"""

from __future__ import annotations

import io
import mmap
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Footer, Header, Metadata, Schema, Statistics

from auv_msgs_util.bag_common import MCAP_MAGIC, BagError, one_line
from auv_msgs_util.mcap_records import (CorruptRecord, SkippedChunk, SkippedSpan, chunk_header,
                                        decompress, index_entries, intact_chunk,
                                        next_intact_chunk)

__all__ = ['McapScan', 'McapSummary', 'RepairableBagError', 'ScannedMessage', 'SkippedChunk',
           'SkippedSpan', 'iter_scan', 'read_summary', 'scan_mcap']


class RepairableBagError(BagError):
    """The bag is damaged or truncated in a way ``auv-servo bag repair`` recovers from
    (``bag_reader`` adds the repair command to the message)."""


@dataclass
class ScannedMessage:
    """One message record as scanned (times [ns], CDR ``data``)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class McapScan:
    """Result of scanning one MCAP file."""

    profile: str = ''
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[ScannedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    complete: bool = False
    good_offset: int = 0
    problem: str = ''
    chunk_count: int = 0
    counts: dict[int, int] = field(default_factory=dict)     # messages per channel id
    # Streaming mode (``on_channel`` given): messages are not collected; each channel's
    # handler ``on_channel(channel, schema)`` returned, if any, gets ``(cdr, log_time_ns)``.
    on_channel: Any = None
    handlers: dict[int, Any] = field(default_factory=dict)
    progress: Any = None                                      # progress(n_bytes) per chunk
    strict_problem: str = ''     # tolerant mode: first thing the strict mode would reject
    log_start: int | None = None                              # lowest log time [ns]
    log_end: int | None = None                                # highest log time [ns]
    unchunked: int = 0                                        # message records outside chunks
    skipped: list[SkippedSpan] = field(default_factory=list)  # tolerant: what was skipped
    # tolerant: the file's own summary, for channels defined only in a skipped chunk and the
    # chunks of a skipped span
    fallback: McapSummary | None = None

    def reject(self, strict: bool, reason: str) -> None:
        """Raise (strict) or note (tolerant) what only the strict mode rejects."""
        if strict:
            raise _Corrupt(reason)
        if not self.strict_problem:
            self.strict_problem = reason

    def note_times(self, lo: int, hi: int) -> None:
        """Widen the log-time range [ns] by ``lo`` .. ``hi``."""
        if self.log_start is None or lo < self.log_start:
            self.log_start = lo
        if self.log_end is None or hi > self.log_end:
            self.log_end = hi


def _register_channel(scan: McapScan, ch: Channel) -> None:
    scan.channels[ch.id] = ch
    if ch.id not in scan.counts:
        scan.counts[ch.id] = 0
        if scan.on_channel is not None:
            scan.handlers[ch.id] = scan.on_channel(ch, scan.schemas.get(ch.schema_id))


def _adopt_channel(scan: McapScan, cid: int) -> bool:
    """Register channel ``cid`` (and its schema) from the summary a tolerant scan was given
    (its definition was in a skipped chunk); False if it has none."""
    s = scan.fallback
    if s is None or cid not in s.channels:
        return False
    ch = s.channels[cid]
    if ch.schema_id in s.schemas and ch.schema_id not in scan.schemas:
        scan.schemas[ch.schema_id] = s.schemas[ch.schema_id]
    scan.reject(False, f'channel {cid} is defined only in the summary')
    _register_channel(scan, ch)
    return True


class _StrictStream(ReadDataStream):
    """ReadDataStream that refuses short reads."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise _Corrupt('record body ends early')
        return data


def _body_stream(body: bytes) -> _StrictStream:
    return _StrictStream(io.BytesIO(body))


_Corrupt = CorruptRecord
_MSG_HDR = struct.Struct('<HIQQ')
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
_REC_HDR = struct.Struct('<BQ')


def _parse_chunk_records(data: bytes, scan: McapScan, *, strict: bool,
                         want_data: bool = True) -> tuple[int, int, int]:
    """Parse a decompressed chunk; return (messages, lowest and highest log time)."""
    pos, n = 0, len(data)
    count, lo, hi = 0, -1, -1
    counts, handlers, streaming = scan.counts, scan.handlers, scan.on_channel is not None
    append = scan.messages.append
    unpack_rec, unpack_msg = _REC_HDR.unpack_from, _MSG_HDR.unpack_from
    while pos < n:
        if pos + 9 > n:
            raise _Corrupt('chunk ends inside a record header')
        opcode, length = unpack_rec(data, pos)
        start, end = pos + 9, pos + 9 + length
        if end > n:
            raise _Corrupt('chunk record overruns its chunk')
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise _Corrupt('message record too short')
            cid, seq, log_t, pub_t = unpack_msg(data, start)
            if cid not in counts and not _adopt_channel(scan, cid):
                raise _Corrupt(f'message refers to unknown channel {cid}')
            counts[cid] += 1
            count += 1
            if lo < 0 or log_t < lo:
                lo = log_t
            if log_t > hi:
                hi = log_t
            if streaming:
                handler = handlers.get(cid)
                if handler is not None:
                    handler(data[start + 22:end], log_t)
            else:
                append(ScannedMessage(cid, seq, log_t, pub_t,
                            bytes(data[start + 22:end]) if want_data else b''))
        elif opcode == Opcode.SCHEMA:
            sch = Schema.read(_body_stream(data[start:end]))
            scan.schemas[sch.id] = sch
        elif opcode == Opcode.CHANNEL:
            ch = Channel.read(_body_stream(data[start:end]))
            if ch.schema_id and ch.schema_id not in scan.schemas:
                scan.reject(strict, f'channel {ch.id} refers to unknown schema {ch.schema_id}')
            _register_channel(scan, ch)
        else:
            scan.reject(strict, f'unexpected record opcode {opcode:#x} inside a chunk')
        pos = end
    return count, lo, hi


def iter_scan(path: Path, *, strict: bool, want_data: bool = True,
              on_channel: Any = None, progress: Any = None,
              fallback: McapSummary | None = None) -> Iterator[McapScan]:
    """Scan an MCAP file record by record, yielding the scan after every chunk.

    ``strict``: every inconsistency raises :class:`BagError`, the summary must be present
    and all CRCs must match (a chunk's CRC is checked before its messages are yielded; the
    file-wide checks raise after the last yield). Otherwise skip damaged chunks and
    records (see the module docstring): ``problem`` is the first damage, ``skipped`` lists
    every skip; ``fallback`` (the file's summary, if readable) defines the channels of a
    skipped chunk and tells which chunks a damaged span held.
    With ``on_channel`` the messages are streamed to per-channel handlers instead of
    collected (see :class:`McapScan`); else a consumer may take and clear ``scan.messages``
    at each yield, holding one chunk at a time. The last yield is the finished scan.
    """
    scan = McapScan(on_channel=on_channel, progress=progress,
                    fallback=None if strict else fallback)
    try:
        fh = open(path, 'rb')
    except FileNotFoundError:
        raise BagError(f'bag file not found: {path}') from None
    except OSError as exc:
        raise BagError(f'cannot open bag file {path}: {one_line(exc)}') from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size < len(MCAP_MAGIC) or fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{path} is not an MCAP file (bad magic bytes)')
        buf: Any = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield from _scan_buffer(buf, size, scan, strict=strict, want_data=want_data,
                                    path=path)
        finally:
            buf.close()
    yield scan


def scan_mcap(path: Path, *, strict: bool, want_data: bool = True,
              on_channel: Any = None, progress: Any = None,
              fallback: McapSummary | None = None) -> McapScan:
    """Scan a whole MCAP file (see :func:`iter_scan`) and return the finished scan."""
    scan = McapScan()
    for scan in iter_scan(path, strict=strict, want_data=want_data, on_channel=on_channel,
                          progress=progress, fallback=fallback):
        pass
    return scan


def _chunk_data(buf: Any, pos: int, comp: str, payload: int, end: int, usize: int,
                ucrc: int, scan: McapScan, strict: bool) -> bytes:
    """The decompressed, CRC-checked records of the chunk at ``pos``."""
    try:
        data = decompress(comp, buf[payload:end], usize)
    except zstandard.ZstdError as exc:
        raise _Corrupt(f'chunk does not decompress ({exc})') from None
    crc_ok = bool(ucrc) and zlib.crc32(data) == ucrc
    if ucrc and not crc_ok:
        raise _Corrupt(f'chunk CRC mismatch at byte {pos}')
    if len(data) != usize:
        if strict or not crc_ok:
            raise _Corrupt('chunk decompresses to the wrong size')
        scan.reject(strict, f'chunk at byte {pos} has a wrong uncompressed size')
    return data


def _note_index(chunk: SkippedChunk, buf: Any, start: int, length: int) -> None:
    entry = index_entries(buf, start, length)
    if entry is None:
        return
    if chunk.per_channel is None:
        chunk.per_channel = {}
    chunk.per_channel[entry[0]] = entry[1]


def _summary_chunks(buf: Any, size: int, summary: McapSummary, lo: int, hi: int) \
        -> list[SkippedChunk]:
    """The chunks the summary's chunk index puts in bytes ``lo..hi``, with the message
    counts of their message indexes where those are readable."""
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        if not lo <= ci.chunk_start_offset < hi:
            continue
        chunk = SkippedChunk(ci.chunk_start_offset, ci.message_start_time,
                             ci.message_end_time, {})
        for cid, off in ci.message_index_offsets.items():
            entry = None
            if off + 9 <= size:
                opcode, length = _REC_HDR.unpack_from(buf, off)
                if opcode == Opcode.MESSAGE_INDEX and off + 9 + length <= size:
                    entry = index_entries(buf, off + 9, length)
            if entry is None or entry[0] != cid:
                chunk.per_channel = None
                break
            assert chunk.per_channel is not None
            chunk.per_channel[cid] = entry[1]
        out.append(chunk)
    return out


def _skip(scan: McapScan, buf: Any, size: int, lo: int, hi: int, reason: str) -> SkippedSpan:
    """Note bytes ``lo..hi`` as skipped (damaged), with the chunks they held if known."""
    span = SkippedSpan(lo, hi, reason, prev_ns=scan.log_end)
    if scan.fallback is not None and scan.fallback.chunk_indexes:
        span.chunks = _summary_chunks(buf, size, scan.fallback, lo, hi)
        span.complete = True
    elif lo + 9 + 16 <= size and buf[lo] == Opcode.CHUNK:
        t0, t1 = struct.unpack_from('<QQ', buf, lo + 9)
        if t0 <= t1:
            span.chunks = [SkippedChunk(lo, t0, t1, None)]
    scan.skipped.append(span)
    if not scan.problem:
        scan.problem = reason
    return span


def _scan_buffer(buf: Any, size: int, scan: McapScan, *, strict: bool, want_data: bool,
                 path: Path) -> Iterator[McapScan]:
    pos = len(MCAP_MAGIC)
    scan.good_offset = pos
    seen_header = False
    summary_start_pos: int | None = None
    stat_checked_counts: dict[int, int] = {}
    chunk_offsets: list[int] = []
    chunk_index_offsets: list[int] = []
    dropped: SkippedChunk | None = None        # a skipped chunk whose message indexes follow
    while True:
        try:
            if pos + 9 > size:
                raise _Corrupt('file ends inside a record header (truncated)')
            opcode, length = _REC_HDR.unpack_from(buf, pos)
            start, end = pos + 9, pos + 9 + length
            if end > size:
                raise _Corrupt(f'record at byte {pos} overruns the end of the file '
                               '(truncated)')
            if opcode != Opcode.MESSAGE_INDEX:
                dropped = None
            if (not strict and seen_header and summary_start_pos is None
                    and opcode != Opcode.CHUNK and intact_chunk(buf, size, pos)):
                scan.reject(strict, f'chunk at byte {pos} has a damaged opcode')
                opcode = Opcode.CHUNK
            if not seen_header:
                if opcode != Opcode.HEADER:
                    raise _Corrupt('first record is not an MCAP header')
                hdr = Header.read(_body_stream(buf[start:end]))
                scan.profile = hdr.profile
                if hdr.profile != 'ros2':
                    scan.reject(strict, f"MCAP profile is {hdr.profile!r}, expected 'ros2'")
                seen_header = True
            elif opcode == Opcode.CHUNK:
                t0, t1, usize, ucrc, comp, payload = chunk_header(buf, start, length)
                n0 = len(scan.messages)
                counts0 = None if strict else dict(scan.counts)
                try:
                    data = _chunk_data(buf, pos, comp, payload, end, usize, ucrc, scan, strict)
                    count, lo, hi = _parse_chunk_records(data, scan, strict=strict,
                                                         want_data=want_data)
                except (_Corrupt, McapError, struct.error, UnicodeDecodeError, ValueError,
                        IndexError) as exc:
                    if strict or counts0 is None:
                        raise
                    del scan.messages[n0:]          # a chunk is kept whole or not at all
                    for k in scan.counts:
                        scan.counts[k] = counts0.get(k, 0)
                    reason = str(exc) if isinstance(exc, _Corrupt) else \
                        f'malformed chunk at byte {pos}: {one_line(exc)}'
                    span = _skip(scan, buf, size, pos, end, reason)
                    if not span.chunks or span.chunks[0].offset != pos:
                        span.chunks = [SkippedChunk(pos, t0, t1, None)]
                    span.complete = True
                    dropped = span.chunks[0]
                    pos = end
                    continue
                if count and (lo != t0 or hi != t1):
                    scan.reject(strict, 'chunk time range does not match its messages')
                if count:
                    scan.note_times(lo, hi)
                    if scan.skipped and scan.skipped[-1].next_ns is None:
                        scan.skipped[-1].next_ns = lo
                scan.chunk_count += 1
                chunk_offsets.append(pos)
                if scan.progress is not None:
                    scan.progress(end - pos)
                pos = end
                if summary_start_pos is None:
                    scan.good_offset = pos
                yield scan
                continue
            elif opcode == Opcode.MESSAGE:
                if length < 22:
                    raise _Corrupt('message record too short')
                cid, seq, log_t, pub_t = _MSG_HDR.unpack_from(buf, start)
                if cid not in scan.counts and not _adopt_channel(scan, cid):
                    raise _Corrupt(f'message refers to unknown channel {cid}')
                scan.counts[cid] += 1
                scan.unchunked += 1
                scan.note_times(log_t, log_t)
                if scan.on_channel is not None:
                    handler = scan.handlers.get(cid)
                    if handler is not None:
                        handler(bytes(buf[start + 22:end]), log_t)
                else:
                    scan.messages.append(ScannedMessage(cid, seq, log_t, pub_t,
                                              bytes(buf[start + 22:end]) if want_data
                                              else b''))
            elif opcode == Opcode.SCHEMA:
                sch = Schema.read(_body_stream(buf[start:end]))
                if summary_start_pos is None or sch.id not in scan.schemas:
                    scan.schemas[sch.id] = sch
                elif scan.schemas[sch.id].data != sch.data:
                    scan.reject(strict, f'summary schema {sch.id} differs from the data section')
            elif opcode == Opcode.CHANNEL:
                ch = Channel.read(_body_stream(buf[start:end]))
                if ch.schema_id and ch.schema_id not in scan.schemas:
                    scan.reject(strict, f'channel {ch.id} refers to unknown schema '
                                f'{ch.schema_id}')
                if summary_start_pos is None or ch.id not in scan.channels:
                    _register_channel(scan, ch)
                elif (scan.channels[ch.id].topic != ch.topic
                      or scan.channels[ch.id].metadata != ch.metadata):
                    scan.reject(strict, f'summary channel {ch.id} differs from the data '
                                'section')
            elif opcode == Opcode.MESSAGE_INDEX:
                # one entry per message: covered by the data-section CRC, not parsed (but
                # checked when tolerant, and counted for a skipped chunk)
                if not strict and summary_start_pos is None:
                    if index_entries(buf, start, length) is None:
                        raise _Corrupt(f'malformed message index at byte {pos}')
                    if dropped is not None:
                        _note_index(dropped, buf, start, length)
            elif opcode == Opcode.METADATA:
                md = Metadata.read(_body_stream(buf[start:end]))
                scan.metadata[md.name] = md.metadata
            elif opcode == Opcode.DATA_END:
                (crc,) = struct.unpack_from('<I', buf, start) if length >= 4 else (0,)
                if crc and zlib.crc32(buf[0:pos]) != crc:
                    if strict:
                        raise _Corrupt('data section CRC mismatch (file is corrupted)')
                    scan.reject(strict, 'data section CRC mismatch')
                summary_start_pos = end
                scan.good_offset = pos
            elif opcode == Opcode.STATISTICS:
                scan.statistics = Statistics.read(_body_stream(buf[start:end]))
                stat_checked_counts = dict(scan.statistics.channel_message_counts)
            elif opcode == Opcode.CHUNK_INDEX:
                ci = ChunkIndex.read(_body_stream(buf[start:end]))
                chunk_index_offsets.append(ci.chunk_start_offset)
            elif opcode == Opcode.FOOTER:
                ft = Footer.read(_body_stream(buf[start:end]))
                if bytes(buf[end:end + 8]) != MCAP_MAGIC or end + 8 != size:
                    raise _Corrupt('missing or damaged closing magic after the footer')
                if ft.summary_crc:
                    s0 = ft.summary_start or pos
                    if zlib.crc32(buf[s0:pos + 25]) != ft.summary_crc:
                        raise _Corrupt('summary CRC mismatch (file is corrupted)')
                scan.complete = True
                break
            elif opcode in (Opcode.METADATA_INDEX, Opcode.ATTACHMENT,
                            Opcode.ATTACHMENT_INDEX, Opcode.SUMMARY_OFFSET):
                pass
            elif opcode == Opcode.HEADER:
                raise _Corrupt(f'unexpected record opcode {opcode:#x} at byte {pos}')
            elif opcode < 0x80 and opcode not in _KNOWN_OPCODES:
                scan.reject(strict, f'unexpected record opcode {opcode:#x} at byte {pos}')
            pos = end
            if summary_start_pos is None:
                scan.good_offset = pos
            continue
        except _Corrupt as exc:
            problem = str(exc)
        except (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
            problem = f'malformed record at byte {pos}: {one_line(exc)}'
        if strict or not seen_header or summary_start_pos is not None or pos >= size:
            scan.problem = scan.problem or problem
            break
        # tolerant: skip to the next intact chunk (or drop the rest of the file)
        nxt = next_intact_chunk(buf, size, pos + 1)
        _skip(scan, buf, size, pos, size if nxt is None else nxt, problem)
        if nxt is None:
            break
        pos = nxt
    if not seen_header and not scan.problem:
        scan.problem = 'no MCAP header record'
    if strict and scan.problem:
        raise RepairableBagError(f'{path} is corrupted or truncated: {scan.problem}')
    if scan.statistics is not None:
        if scan.statistics.message_count != sum(scan.counts.values()) or any(
                stat_checked_counts.get(k, 0) != v for k, v in scan.counts.items() if v):
            _final_reject(scan, strict, f'{path} is corrupted: statistics do not match its '
                          'messages')
    if chunk_index_offsets and sorted(chunk_index_offsets) != chunk_offsets:
        _final_reject(scan, strict, f'{path} is corrupted: chunk index does not match its '
                      'chunks')


def _final_reject(scan: McapScan, strict: bool, reason: str) -> None:
    if strict:
        raise RepairableBagError(reason)
    if not scan.strict_problem:
        scan.strict_problem = reason


@dataclass
class McapSummary:
    """The summary section of a complete MCAP file (see :func:`read_summary`)."""

    profile: str
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics | None
    chunk_indexes: list[ChunkIndex]


def read_summary(path: Path) -> McapSummary | None:
    """Read only the header and the summary section (footer, summary CRC checked).

    Returns ``None`` when the file has no summary (e.g. a writer killed before closing);
    raises :class:`BagError` when the file is not MCAP or its summary is damaged. The data
    section is not read: the strict checks of the data come with :func:`iter_scan`.
    """
    try:
        fh = open(path, 'rb')
    except FileNotFoundError:
        raise BagError(f'bag file not found: {path}') from None
    except OSError as exc:
        raise BagError(f'cannot open bag file {path}: {one_line(exc)}') from None
    tail = 9 + 20 + len(MCAP_MAGIC)
    with fh:
        size = os.fstat(fh.fileno()).st_size
        head = fh.read(len(MCAP_MAGIC) + 9)
        if len(head) < len(MCAP_MAGIC) or head[:len(MCAP_MAGIC)] != MCAP_MAGIC:
            raise BagError(f'{path} is not an MCAP file (bad magic bytes)')
        if size < len(MCAP_MAGIC) + tail:
            return None
        fh.seek(size - tail)
        end = fh.read(tail)
        if end[-len(MCAP_MAGIC):] != MCAP_MAGIC or end[0] != Opcode.FOOTER:
            return None
        try:
            opcode, length = _REC_HDR.unpack_from(head, len(MCAP_MAGIC))
            if opcode != Opcode.HEADER:
                raise _Corrupt('first record is not an MCAP header')
            if len(head) + length > size - tail:
                raise _Corrupt('header record overruns the summary')
            hdr = Header.read(_body_stream(os.pread(fh.fileno(), length, len(head))))
            ft = Footer.read(_body_stream(end[9:29]))
            footer_pos = size - tail
            if not ft.summary_start:
                return None
            if not len(MCAP_MAGIC) < ft.summary_start <= footer_pos:
                raise _Corrupt('footer points outside the file')
            data = os.pread(fh.fileno(), footer_pos + 25 - ft.summary_start, ft.summary_start)
            if ft.summary_crc and zlib.crc32(data) != ft.summary_crc:
                raise _Corrupt('summary CRC mismatch (file is corrupted)')
            out = McapSummary(hdr.profile, {}, {}, None, [])
            pos, n = 0, footer_pos - ft.summary_start
            while pos < n:
                if pos + 9 > n:
                    raise _Corrupt('summary ends inside a record header')
                opcode, length = _REC_HDR.unpack_from(data, pos)
                start, stop = pos + 9, pos + 9 + length
                if stop > n:
                    raise _Corrupt('summary record overruns the footer')
                body = _body_stream(data[start:stop])
                if opcode == Opcode.SCHEMA:
                    sch = Schema.read(body)
                    out.schemas[sch.id] = sch
                elif opcode == Opcode.CHANNEL:
                    ch = Channel.read(body)
                    out.channels[ch.id] = ch
                elif opcode == Opcode.STATISTICS:
                    out.statistics = Statistics.read(body)
                elif opcode == Opcode.CHUNK_INDEX:
                    out.chunk_indexes.append(ChunkIndex.read(body))
                pos = stop
        except _Corrupt as exc:
            raise RepairableBagError(f'{path} is corrupted: {exc}') from None
        except (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
            raise RepairableBagError(f'{path} has a malformed summary: {one_line(exc)}') \
                from None
    return out
