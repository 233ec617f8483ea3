"""Complete the durable prefix of an MCAP file in place, without copying it.

When a recording stops on a full disk, the data file is cut back to its last flush (a
sequence of whole chunks and their message indexes). :func:`finish_prefix` appends what a
normal close would have written after them: the ``rosbag2`` metadata record, the data end,
a summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets), the
footer and the closing magic. That takes a few kB (about 100 B per chunk plus the schemas),
which the writer keeps free with a small reserve file; :func:`repair_bag
<auv_msgs_util.bag_repair.repair_bag>` instead rewrites the whole file and needs its size
in free space.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import Iterable, Mapping

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Channel, ChunkIndex, DataEnd, Footer, Metadata, MetadataIndex,
                          Schema, Statistics, SummaryOffset)

from auv_msgs_util.bag_common import MCAP_MAGIC

__all__ = ['MCAP_MAGIC', 'finish_prefix', 'index_chunks']

_REC_HDR = struct.Struct('<BQ')


def index_chunks(path: str | os.PathLike[str], end: int) -> list[ChunkIndex]:
    """Chunk indexes of the whole chunks (with their message indexes) in ``path[:end]``.

    Reads only record headers and chunk headers (no decompression).
    """
    out: list[ChunkIndex] = []
    current: ChunkIndex | None = None
    pos = len(MCAP_MAGIC)
    with open(path, 'rb') as fh:
        while pos + _REC_HDR.size <= end:
            fh.seek(pos)
            opcode, length = _REC_HDR.unpack(fh.read(_REC_HDR.size))
            rec_end = pos + _REC_HDR.size + length
            if rec_end > end:
                break
            if opcode == Opcode.CHUNK:
                head = fh.read(min(length, 4096))
                t0, t1, usize, _crc = struct.unpack_from('<QQQI', head, 0)
                (clen,) = struct.unpack_from('<I', head, 28)
                compression = head[32:32 + clen].decode('utf-8')
                (dlen,) = struct.unpack_from('<Q', head, 32 + clen)
                current = ChunkIndex(message_start_time=t0, message_end_time=t1,
                                     chunk_start_offset=pos, chunk_length=rec_end - pos,
                                     message_index_offsets={}, message_index_length=0,
                                     compression=compression, compressed_size=dlen,
                                     uncompressed_size=usize)
                out.append(current)
            elif opcode == Opcode.MESSAGE_INDEX and current is not None:
                (cid,) = struct.unpack('<H', fh.read(2))
                current.message_index_offsets[cid] = pos
                current.message_index_length += rec_end - pos
            else:
                current = None
            pos = rec_end
    return out


def finish_prefix(path: str | os.PathLike[str], end: int, *, schemas: Iterable[Schema],
                  channels: Iterable[Channel], channel_counts: Mapping[int, int],
                  start_ns: int, end_ns: int, metadata: Mapping[str, Mapping[str, str]]) -> int:
    """Cut ``path`` to ``end`` and append metadata records, summary, footer and magic.

    Parameters
    ----------
    path
        MCAP file whose first ``end`` bytes are whole records (header, chunks, message
        indexes), e.g. the data up to a writer's last fsync.
    end
        Byte offset of the durable prefix.
    schemas, channels
        Every schema and channel record the prefix refers to.
    channel_counts
        Messages per channel id in the prefix.
    start_ns, end_ns
        Log time of the first and last message in the prefix [ns].
    metadata
        Metadata records to add (name -> string map), e.g. ``rosbag2``.

    Returns
    -------
    int
        The new file size [B].

    Raises
    ------
    OSError
        If the tail cannot be written (the file is then cut back to ``end``).
    """
    path = Path(path)
    chunks = index_chunks(path, end)
    b = RecordBuilder()
    meta_index: list[MetadataIndex] = []
    for name, values in metadata.items():
        offset = end + b.count
        Metadata(name=name, metadata=dict(values)).write(b)
        meta_index.append(MetadataIndex(offset=offset, length=end + b.count - offset,
                                        name=name))
    DataEnd(data_section_crc=0).write(b)   # 0: not computed (the chunks carry CRCs)
    summary_start = end + b.count
    schemas, channels = list(schemas), list(channels)
    groups: list[SummaryOffset] = []

    def group(opcode: int, records: Iterable) -> None:
        g0 = b.count
        for rec in records:
            rec.write(b)
        groups.append(SummaryOffset(group_opcode=opcode, group_start=end + g0,
                                    group_length=b.count - g0))

    counts = {int(k): int(v) for k, v in channel_counts.items()}
    group(Opcode.SCHEMA, schemas)
    group(Opcode.CHANNEL, channels)
    group(Opcode.STATISTICS, [Statistics(
        attachment_count=0, channel_count=len(channels), channel_message_counts=counts,
        chunk_count=len(chunks), message_count=sum(counts.values()),
        message_end_time=int(end_ns), message_start_time=int(start_ns),
        metadata_count=len(meta_index), schema_count=len(schemas))])
    group(Opcode.CHUNK_INDEX, chunks)
    group(Opcode.METADATA_INDEX, meta_index)
    summary_offset_start = end + b.count
    for g in groups:
        g.write(b)
    body = b.end()
    summary = body[summary_start - end:]
    crc = zlib.crc32(struct.pack('<BQQQ', Opcode.FOOTER, 8 + 8 + 4, summary_start,
                                 summary_offset_start), zlib.crc32(summary))
    Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
           summary_crc=crc).write(b)
    tail = body + b.end() + MCAP_MAGIC
    fd = os.open(path, os.O_WRONLY)
    try:
        try:
            os.ftruncate(fd, end)
            os.lseek(fd, end, os.SEEK_SET)
            view = memoryview(tail)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except OSError:
            os.ftruncate(fd, end)
            raise
    finally:
        os.close(fd)
    return end + len(tail)
