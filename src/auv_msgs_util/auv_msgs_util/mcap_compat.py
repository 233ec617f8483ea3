"""The one place that touches the ``mcap`` library's private names. No rclpy.

:class:`auv_msgs_util.mcap_chunks.FastWriter` keeps the stock ``mcap.writer.Writer``'s chunk,
message-index and statistics bookkeeping while writing a message record itself, so it needs
the writer's private state (name-mangled ``_Writer__...`` attributes) and the chunk's record
buffer. Every such access in ``src/`` is a function here (``tests/test_library_compat.py``
scans for the names and fails elsewhere); each says which internal it touches and why no
public API does it, and the tests exercise each one against the installed mcap and fail when
its major.minor differs from :data:`CHECKED_ON`.
"""

from __future__ import annotations

from io import BytesIO
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Statistics
    from mcap.writer import Writer

__all__ = ['CHECKED_ON', 'finalize_chunk', 'record_buffer', 'writer_chunk_builder',
           'writer_chunk_size', 'writer_statistics']

#: the mcap version (``importlib.metadata.version('mcap')``) these functions were checked
#: against
CHECKED_ON = '1.6.0'


def writer_statistics(writer: Writer) -> Statistics:
    """The ``Statistics`` record ``writer`` keeps up to date and writes into the summary.

    Touches ``Writer.__statistics`` (``_Writer__statistics``), the live object: a change to
    its counts and times is what ``finish`` writes. The writer has no accessor for it.
    """
    stats: Statistics = writer._Writer__statistics   # type: ignore[attr-defined]
    return stats


def writer_chunk_builder(writer: Writer) -> Any:
    """The chunk being built (``mcap._chunk_builder.ChunkBuilder``), or ``None`` for a writer
    without chunking.

    Touches ``Writer.__chunk_builder`` (``_Writer__chunk_builder``): the writer keeps the one
    builder for its lifetime (reset, not replaced, after each chunk) and exposes neither it nor
    its private module's class.
    """
    return writer._Writer__chunk_builder   # type: ignore[attr-defined]


def writer_chunk_size(writer: Writer) -> int:
    """The uncompressed chunk size [bytes] past which ``writer`` ends a chunk.

    Touches ``Writer.__chunk_size`` (``_Writer__chunk_size``): the constructor's
    ``chunk_size`` is kept only there.
    """
    return int(writer._Writer__chunk_size)   # type: ignore[attr-defined]


def finalize_chunk(writer: Writer) -> None:
    """End ``writer``'s chunk in progress (compress it, write it and its message indexes);
    nothing for a chunk without messages.

    Touches ``Writer.__finalize_chunk()`` (``_Writer__finalize_chunk``): the public
    ``Writer.flush`` does the same and then flushes the output stream, a system call per chunk
    that ``add_message`` (which ends a full chunk) does not make.
    """
    writer._Writer__finalize_chunk()   # type: ignore[attr-defined]


def record_buffer(builder: RecordBuilder) -> BytesIO:
    """The buffer ``builder`` (``mcap.data_stream.RecordBuilder``) writes records into; its
    position is the record's offset in the chunk.

    Touches ``RecordBuilder._buffer``. The public ``RecordBuilder.count`` and ``write`` reach
    the same buffer through a method call each, three per message on the path
    ``FastWriter.add_message`` exists to shorten. ``RecordBuilder.end`` replaces the buffer:
    fetch it again after a chunk ends.
    """
    return builder._buffer
