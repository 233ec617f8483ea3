"""Read rosbag2 MCAP bags: summary, strict validation, messages streamed in log-time order.

:func:`read_bag_info` validates a whole bag (every CRC, record bound, statistics and
``rosbag2`` metadata count) holding only counters. :func:`open_bag` reads just the summary
sections (footer and summary CRC checked) and :meth:`BagReader.messages` then reads the data
once, streamed: each chunk is checked before its messages are returned and the file-wide
checks raise :class:`~auv_msgs_util.bag_common.BagError` at the end, so a command that needs
the topics and then the messages reads the bag once. Damage that ``auv-servo bag repair``
recovers from ends its one-line message with that command (:func:`repair_hint`), whichever
command opened the bag.
"""

from __future__ import annotations

import bisect
import heapq
import os
import shlex
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple

import yaml

from auv_msgs_util.bag_common import BagError, one_line
from auv_msgs_util.mcap_scan import (McapScan, McapSummary, RepairableBagError, iter_scan,
                                     read_summary, scan_mcap)

__all__ = ['BagInfo', 'BagMessage', 'BagReader', 'ChannelRef', 'MessageStream', 'TopicInfo',
           'check_rosbag2_metadata', 'iter_messages', 'open_bag', 'read_bag_info',
           'repair_hint', 'resolve_bag', 'scan_bag', 'topic_infos']


def repair_hint(bag: str | os.PathLike[str]) -> str:
    """What to do about a damaged or truncated bag: the end of its one-line error."""
    return f'to recover the intact messages: auv-servo bag repair {shlex.quote(str(bag))}'


@contextmanager
def _repairable(bag: str | os.PathLike[str]) -> Iterator[None]:
    """Re-raise a :class:`RepairableBagError` as a :class:`BagError` ending with
    :func:`repair_hint` for ``bag`` (the path the user gave)."""
    try:
        yield
    except RepairableBagError as exc:
        raise BagError(f'{one_line(exc)}; {repair_hint(bag)}') from None


class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class TopicInfo:
    """Per-topic summary of a bag."""

    name: str
    type_name: str
    message_count: int
    offered_qos_profiles: str
    type_hash: str
    schema_text: str


@dataclass
class BagInfo:
    """Summary of a bag (see :func:`read_bag_info`)."""

    path: Path
    mcap_files: list[Path]
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int
    profile: str
    complete: bool
    rosbag2_metadata: dict[str, Any] | None = None

    @property
    def duration_ns(self) -> int:
        """End minus start log time [ns]."""
        return max(0, self.end_ns - self.start_ns)



def resolve_bag(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict | None]:
    """Return (bag dir or file, mcap files, parsed metadata.yaml or None).

    Raises
    ------
    BagError
        Missing path, invalid ``metadata.yaml``, a listed file missing, or no ``.mcap``.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_file():
        return p, [p], None
    meta_path = p / 'metadata.yaml'
    if meta_path.is_file():
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
            info = doc['rosbag2_bagfile_information']
            if not isinstance(info['relative_file_paths'], list):
                raise TypeError('relative_file_paths must be a list of file names')
            files = [p / str(x) for x in info['relative_file_paths']]
        except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise BagError(f'{meta_path} is not valid rosbag2 metadata: '
                           f'{one_line(exc)}; {repair_hint(p)}') from None
        if info.get('storage_identifier') != 'mcap':
            raise BagError(f'{p} uses storage {info.get("storage_identifier")!r}, '
                           'only mcap is supported')
        for f in files:
            if not f.is_file():
                raise BagError(f'bag file listed in {meta_path} is missing: {f.name}')
        return p, files, info
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p} contains no metadata.yaml and no .mcap file')
    return p, files, None




def topic_infos(scan: McapScan) -> dict[str, TopicInfo]:
    """Per-topic summary (type, message count, QoS, hash, schema) of a scanned file."""
    out: dict[str, TopicInfo] = {}
    for cid, ch in scan.channels.items():
        sch = scan.schemas.get(ch.schema_id)
        prev = out.get(ch.topic)
        n = scan.counts.get(cid, 0) + (prev.message_count if prev else 0)
        out[ch.topic] = TopicInfo(
            name=ch.topic, type_name=sch.name if sch else '', message_count=n,
            offered_qos_profiles=ch.metadata.get('offered_qos_profiles', ''),
            type_hash=ch.metadata.get('topic_type_hash', ''),
            schema_text=sch.data.decode('utf-8', 'replace') if sch else '')
    return out


def check_rosbag2_metadata(path: Path, scan: McapScan, infos: Mapping[str, TopicInfo]) \
        -> dict[str, Any] | None:
    """Check the ``rosbag2`` metadata record's counts against the scanned messages.

    Returns the parsed record (``None`` without one); raises :class:`BagError` if it is
    malformed or its counts differ.
    """
    rec = scan.metadata.get('rosbag2')
    if rec is None:
        return None
    try:
        meta = yaml.safe_load(rec.get('serialized_metadata', ''))
        listed = {t['topic_metadata']['name']: int(t['message_count'])
                  for t in meta.get('topics_with_message_count') or []}
        total = int(meta['message_count'])
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise RepairableBagError(f'{path} has a corrupted rosbag2 metadata record: '
                                 f'{one_line(exc)}') from None
    actual = {k: v.message_count for k, v in infos.items()}
    if total != sum(scan.counts.values()) or any(actual.get(k, 0) != v
                                                 for k, v in listed.items()):
        raise RepairableBagError(f'{path} is corrupted: rosbag2 metadata counts do not match '
                                 'messages')
    return meta


def _merge_topics(topics: dict[str, TopicInfo], infos: Mapping[str, TopicInfo]) -> None:
    for name, ti in infos.items():
        if name in topics:
            topics[name].message_count += ti.message_count
        else:
            topics[name] = ti


def read_bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summarize a bag folder or ``.mcap`` file (topics, types, counts, start/end [ns]).

    Validates every file completely (memory: counters only, whatever the bag's size).

    Raises
    ------
    BagError
        Missing, not MCAP, truncated or corrupted input (one-line reason; ending with
        :func:`repair_hint` where a repair recovers it).
    """
    with _repairable(path):
        return _read_bag_info(path)


def _read_bag_info(path: str | os.PathLike[str]) -> BagInfo:
    root, files, meta = resolve_bag(path)
    topics: dict[str, TopicInfo] = {}
    start, end, total, profile, complete = None, None, 0, '', True
    for f in files:
        scan = scan_mcap(f, strict=True, on_channel=lambda _ch, _sch: None)
        infos = topic_infos(scan)
        check_rosbag2_metadata(f, scan, infos)
        profile = scan.profile
        complete = complete and scan.complete
        _merge_topics(topics, infos)
        if scan.log_start is not None and scan.log_end is not None:
            start = scan.log_start if start is None else min(start, scan.log_start)
            end = scan.log_end if end is None else max(end, scan.log_end)
        total += sum(scan.counts.values())
    return BagInfo(path=root, mcap_files=files, topics=topics, message_count=total,
                   start_ns=start or 0, end_ns=end or 0, profile=profile, complete=complete,
                   rosbag2_metadata=meta)


def _summary_topics(s: McapSummary) -> dict[str, TopicInfo]:
    assert s.statistics is not None
    counts = s.statistics.channel_message_counts
    out: dict[str, TopicInfo] = {}
    for cid, ch in s.channels.items():
        sch = s.schemas.get(ch.schema_id)
        prev = out.get(ch.topic)
        out[ch.topic] = TopicInfo(
            name=ch.topic, type_name=sch.name if sch else '',
            message_count=int(counts.get(cid, 0)) + (prev.message_count if prev else 0),
            offered_qos_profiles=ch.metadata.get('offered_qos_profiles', ''),
            type_hash=ch.metadata.get('topic_type_hash', ''),
            schema_text=sch.data.decode('utf-8', 'replace') if sch else '')
    return out


class BagReader:
    """A bag opened from its summaries (see :func:`open_bag`).

    Attributes
    ----------
    info
        :class:`BagInfo` from the summary sections (the data are checked by
        :meth:`messages`).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        with _repairable(path):
            self._open(path)

    def _open(self, path: str | os.PathLike[str]) -> None:
        root, files, meta = resolve_bag(path)
        self._bag = path
        self.files = files
        self._release_times: list[list[int] | None] = []
        topics: dict[str, TopicInfo] = {}
        start, end, total, profile = None, None, 0, ''
        for f in files:
            s = read_summary(f)
            if s is None:
                raise RepairableBagError(f'{f} is truncated or incomplete (no summary)')
            if s.statistics is None:     # not written by rosbag2 or this package: count
                info = _read_bag_info(f)
                _merge_topics(topics, info.topics)
                n, lo, hi = info.message_count, info.start_ns, info.end_ns
                self._release_times.append(None)
            else:
                _merge_topics(topics, _summary_topics(s))
                n = int(s.statistics.message_count)
                lo, hi = s.statistics.message_start_time, s.statistics.message_end_time
                self._release_times.append(_release_times(s))
            profile = s.profile
            if n:
                start = lo if start is None else min(start, lo)
                end = hi if end is None else max(end, hi)
            total += n
        self.info = BagInfo(path=root, mcap_files=files, topics=topics, message_count=total,
                            start_ns=start or 0, end_ns=end or 0, profile=profile,
                            complete=True, rosbag2_metadata=meta)

    def messages(self, topics: Iterable[str] | None = None) -> MessageStream:
        """Stream the messages (all, or of ``topics``) in log-time order; one data read.

        Corrupt data raise :class:`BagError` during the iteration: a chunk's messages are
        returned only after its CRC and bounds were checked, and the file-wide checks
        (data-section CRC, statistics, chunk index, rosbag2 counts) raise before the last
        chunk's messages are returned.
        """
        return MessageStream(self.files, self._release_times,
                             set(topics) if topics is not None else None, bag=self._bag)


def _release_times(s: McapSummary) -> list[int] | None:
    """Lowest log time [ns] of the chunks after the k-th (file order), k = 0..n-1; -1 after
    the last chunk (its messages wait for the file-wide checks)."""
    if not s.chunk_indexes:
        return None
    starts = [ci.message_start_time for ci in
              sorted(s.chunk_indexes, key=lambda ci: ci.chunk_start_offset)]
    out = [_NEVER] * (len(starts) + 1)
    for k in range(len(starts) - 1, -1, -1):
        out[k] = min(starts[k], out[k + 1])
    out[-1] = -1
    return out


_NEVER = 2**64


class MessageStream(Iterator[BagMessage]):
    """Iterator of :meth:`BagReader.messages`, holding as few messages as the order allows.

    A chunk's messages are held until no later chunk (by the chunk index) starts before
    them; for a bag recorded in log-time order that is one chunk. ``held`` and ``max_held``
    count the messages held now and at most: a deterministic proxy of the memory used.
    """

    def __init__(self, files: list[Path], release: list[list[int] | None],
                 wanted: set[str] | None, bag: str | os.PathLike[str] | None = None) -> None:
        self.held = 0
        self._bag = bag
        self.max_held = 0
        self._wanted = wanted
        streams = [self._file_messages(fi, f, release[fi]) for fi, f in enumerate(files)]
        merged = heapq.merge(*streams, key=lambda r: (r[0], r[1], r[2]))
        self._it = (r[3] for r in merged)

    def __iter__(self) -> MessageStream:
        return self

    def __next__(self) -> BagMessage:
        return next(self._it)

    def _file_messages(self, fi: int, path: Path, release: list[int] | None) \
            -> Iterator[tuple[int, int, int, BagMessage]]:
        with _repairable(path if self._bag is None else self._bag):
            yield from self._file_rows(fi, path, release)

    def _file_rows(self, fi: int, path: Path, release: list[int] | None) \
            -> Iterator[tuple[int, int, int, BagMessage]]:
        held: list[tuple[int, int, int, BagMessage]] = []      # sorted
        names: dict[int, tuple[str, str]] = {}
        wanted = self._wanted
        seq = 0
        scan = McapScan()
        for scan in iter_scan(path, strict=True):
            if scan.messages:
                rows = []
                for m in scan.messages:
                    name = names.get(m.channel_id)
                    if name is None:
                        ch = scan.channels[m.channel_id]
                        sch = scan.schemas.get(ch.schema_id)
                        name = names[m.channel_id] = (ch.topic, sch.name if sch else '')
                    seq += 1
                    if wanted is None or name[0] in wanted:
                        rows.append((m.log_time, fi, seq, BagMessage(
                            name[0], name[1], m.data, m.log_time, m.publish_time)))
                scan.messages.clear()
                held += rows
                held.sort(key=_order)        # runs already sorted: linear for in-order bags
                self.held += len(rows)
                self.max_held = max(self.max_held, self.held)
            k = scan.chunk_count
            bound = -1 if release is None or scan.unchunked or k >= len(release) \
                else release[k]
            if held and held[0][0] <= bound:
                cut = bisect.bisect_right(held, bound, key=_time)
                self.held -= cut
                yield from held[:cut]
                del held[:cut]
        check_rosbag2_metadata(path, scan, topic_infos(scan))
        self.held -= len(held)
        yield from held


def _order(row: tuple[int, int, int, BagMessage]) -> tuple[int, int]:
    return row[0], row[2]


def _time(row: tuple[int, int, int, BagMessage]) -> int:
    return row[0]


@dataclass
class ChannelRef:
    """What :func:`scan_bag` tells a channel handler factory about a channel."""

    topic: str
    schema_id: int
    type_name: str = ''


def scan_bag(path: str | os.PathLike[str], on_channel: Any, *, progress: Any = None) -> int:
    """Validate a bag and call the handler ``on_channel(channel)`` returns for each message.

    ``on_channel(ch)`` gets a :class:`ChannelRef` and returns ``None`` (skip its messages)
    or ``handler(cdr_bytes, log_time_ns)``. ``progress(n_bytes)`` is called per chunk.
    Messages arrive in file order, nothing is held. Returns the number of messages. Every
    check of :func:`read_bag_info` is made.

    Raises
    ------
    BagError
        Missing, not MCAP, truncated or corrupted input (one-line reason; ending with
        :func:`repair_hint` where a repair recovers it).
    """
    with _repairable(path):
        return _scan_bag(path, on_channel, progress)


def _scan_bag(path: str | os.PathLike[str], on_channel: Any, progress: Any) -> int:
    def register(ch: Any, schema: Any) -> Any:
        return on_channel(ChannelRef(ch.topic, ch.schema_id, schema.name if schema else ''))

    _, files, _ = resolve_bag(path)
    total = 0
    for f in files:
        scan = scan_mcap(f, strict=True, on_channel=register, progress=progress)
        check_rosbag2_metadata(f, scan, topic_infos(scan))
        total += sum(scan.counts.values())
    return total


def open_bag(path: str | os.PathLike[str]) -> BagReader:
    """Open a bag folder or ``.mcap`` file from its summaries (no data read yet).

    Raises
    ------
    BagError
        Missing, not MCAP, incomplete (no summary) or a damaged summary (one-line reason).
    """
    return BagReader(path)


def iter_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None) \
        -> MessageStream:
    """Return an iterator over a bag's messages in log-time order, streamed.

    The bag is opened (summaries checked) here; its data are read once during the
    iteration, with memory bounded by the chunks that overlap in log time (one chunk for a
    bag recorded in order), whatever the bag's size. Corrupt data raise :class:`BagError`
    during the iteration (see :meth:`BagReader.messages`).

    Parameters
    ----------
    path
        Bag folder or ``.mcap`` file.
    topics
        Only these topics (all when ``None``).

    Returns
    -------
    MessageStream
        ``BagMessage(topic, type_name, cdr_bytes, log_time_ns, publish_time_ns)``; ties
        keep file order.
    """
    return open_bag(path).messages(topics)
