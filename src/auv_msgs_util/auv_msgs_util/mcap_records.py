"""MCAP record framing and the checks of one chunk, shared by the scanner and its resync.

A tolerant scan (:mod:`auv_msgs_util.mcap_scan`) that meets a damaged record looks for the
next *intact* chunk (:func:`intact_chunk`: a chunk record whose fields add up, that
decompresses and whose CRC matches, or whose records are whole where it has no CRC), and
notes what it skipped as :class:`SkippedSpan` / :class:`SkippedChunk`. No rclpy.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import Any

import zstandard
from mcap.opcode import Opcode

__all__ = ['CHUNK_OPCODE', 'CorruptRecord', 'REC_HDR', 'SkippedChunk', 'SkippedSpan',
           'chunk_header', 'decompress', 'index_entries', 'intact_chunk', 'next_intact_chunk',
           'records_framed']

REC_HDR = struct.Struct('<BQ')      # opcode, record length
CHUNK_OPCODE = bytes([Opcode.CHUNK])


@dataclass
class SkippedChunk:
    """A chunk a tolerant scan could not keep.

    ``per_channel`` maps a channel id to [message count, lowest, highest log time [ns]]
    from the chunk's message indexes; ``None`` if those were not readable.
    """

    offset: int
    start_ns: int
    end_ns: int
    per_channel: dict[int, list[int]] | None


@dataclass
class SkippedSpan:
    """Bytes ``start .. end`` a tolerant scan skipped (damaged or cut), and why.

    ``chunks``: the chunks lost in them; ``complete``: that list is known to be all of them
    (the span is one chunk, or the summary's chunk index covers it). ``prev_ns`` /
    ``next_ns``: the highest kept log time before and the lowest after the span [ns].
    """

    start: int
    end: int
    reason: str
    chunks: list[SkippedChunk] = field(default_factory=list)
    complete: bool = False
    prev_ns: int | None = None
    next_ns: int | None = None


class CorruptRecord(Exception):
    """A record is damaged, cut or inconsistent (the scan turns it into a problem)."""


def decompress(compression: str, payload: bytes, size: int) -> bytes:
    """A chunk's records from its ``payload`` (``size``: its uncompressed size [B])."""
    if compression == 'zstd':
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == '':
        return payload
    if compression == 'lz4':
        try:
            import lz4.frame
        except ImportError:
            raise CorruptRecord('lz4-compressed chunk but the lz4 module is not installed') \
                from None
        return lz4.frame.decompress(payload)
    raise CorruptRecord(f'unsupported chunk compression {compression!r}')


def records_framed(data: bytes) -> bool:
    """True if ``data`` is a sequence of whole message, schema and channel records."""
    pos, n = 0, len(data)
    while pos < n:
        if pos + 9 > n:
            return False
        opcode, length = REC_HDR.unpack_from(data, pos)
        pos += 9 + length
        if pos > n or opcode not in (Opcode.MESSAGE, Opcode.SCHEMA, Opcode.CHANNEL):
            return False
    return True


def intact_chunk(buf: Any, size: int, pos: int) -> bool:
    """True if bytes ``pos..`` hold a whole chunk record (any opcode byte): its fields add up,
    it decompresses, and its CRC matches (its records are whole where it has no CRC)."""
    if pos + 9 + 40 > size:
        return False
    (length,) = struct.unpack_from('<Q', buf, pos + 1)
    if pos + 9 + length > size:
        return False
    try:
        t0, t1, usize, ucrc, comp, payload = chunk_header(buf, pos + 9, length)
        if comp not in ('', 'zstd', 'lz4') or t0 > t1 or usize > 1 << 32:
            return False
        data = decompress(comp, buf[payload:pos + 9 + length], usize)
    except Exception:        # any failure: not an intact chunk
        return False
    if ucrc:
        return zlib.crc32(data) == ucrc
    return len(data) == usize and records_framed(data)


def next_intact_chunk(buf: Any, size: int, pos: int) -> int | None:
    """Offset of the first intact chunk record (:func:`intact_chunk`) at or after ``pos``."""
    while pos + 9 + 40 <= size:
        pos = buf.find(CHUNK_OPCODE, pos)
        if pos < 0:
            return None
        if intact_chunk(buf, size, pos):
            return pos
        pos += 1
    return None


def index_entries(buf: Any, start: int, length: int) -> tuple[int, list[int]] | None:
    """(channel id, [count, lowest, highest log time]) of a message index record body, or
    ``None`` if it is malformed."""
    if length < 6:
        return None
    cid, n = struct.unpack_from('<HI', buf, start)
    if 6 + n != length or n % 16:
        return None
    if not n:
        return cid, [0, -1, -1]
    times = struct.unpack_from(f'<{n // 8}Q', buf, start + 6)[0::2]
    return cid, [len(times), min(times), max(times)]


def chunk_header(buf: Any, start: int, length: int) -> tuple[int, int, int, int, str, int]:
    """(start, end log time, uncompressed size, CRC, compression, payload offset) of the
    chunk record body at ``start``; :class:`CorruptRecord` if its fields do not add up."""
    if length < 40:
        raise CorruptRecord('chunk record too short')
    t0, t1, usize, ucrc, clen = struct.unpack_from('<QQQII', buf, start)
    if 32 + clen + 8 > length:
        raise CorruptRecord('chunk header is inconsistent')
    comp = bytes(buf[start + 32:start + 32 + clen]).decode('utf-8')
    (dlen,) = struct.unpack_from('<Q', buf, start + 32 + clen)
    if 40 + clen + dlen != length:
        raise CorruptRecord('chunk payload size does not match its record')
    return t0, t1, usize, ucrc, comp, start + 40 + clen
