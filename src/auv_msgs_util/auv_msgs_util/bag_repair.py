"""Repair a damaged or truncated bag, keeping every intact message and the original.

One tolerant scan of each file (:mod:`auv_msgs_util.mcap_scan`) keeps the messages of every
intact chunk: a chunk that fails its CRC or does not decompress is skipped whole, a damaged
record header makes the scan resume at the next intact chunk, a cut tail (a killed recorder)
is dropped. What was skipped is reported per topic (count and log-time range, from the
skipped chunk's message indexes or the summary's chunk index). A file the strict reader
accepts is left as it is; a damaged one is rewritten complete (summary, statistics,
``rosbag2`` metadata record) and its original kept beside it as ``<name>.damaged`` (or the
repaired bag goes to another folder, the input untouched); ``metadata.yaml`` is rewritten
to match what was kept. Completing a prefix in place after a full disk is
:mod:`auv_msgs_util.mcap_finish`.
"""

from __future__ import annotations

import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import TopicInfo, check_rosbag2_metadata, resolve_bag, topic_infos
from auv_msgs_util.bag_writer import (RESERVE_NAME, Rosbag2Writer, bag_metadata_dict,
                                      prepare_bag_dir, write_metadata_yaml)
from auv_msgs_util.mcap_scan import McapScan, SkippedSpan, read_summary, scan_mcap

__all__ = ['DAMAGED_SUFFIX', 'FileRepair', 'RepairReport', 'repair_bag']

#: Appended to the name of a file a repair replaced in place (the original, kept).
DAMAGED_SUFFIX = '.damaged'


@dataclass
class FileRepair:
    """What :func:`repair_bag` did with one ``.mcap`` file of a bag.

    ``skipped`` lists the damaged byte ranges (with the chunks lost in them), ``topic_of``
    maps the original file's channel ids to topics, ``original`` is where the damaged
    original was kept (in place) and ``problem`` the first damage found ('' if intact).
    """

    name: str
    repaired: bool
    messages_kept: int
    topic_counts: dict[str, int]
    bytes_before: int
    bytes_after: int
    problem: str = ''
    skipped: list[SkippedSpan] = field(default_factory=list)
    topic_of: dict[int, str] = field(default_factory=dict)
    original: Path | None = None
    start_ns: int | None = None
    end_ns: int | None = None

    def dropped(self) -> tuple[dict[str, list[int]], bool]:
        """Messages dropped per topic ([count, first, last log time [ns]]) and whether that
        is all of them (False where a lost chunk's index is lost too)."""
        out: dict[str, list[int]] = {}
        known = True
        for span in self.skipped:
            known = known and span.complete
            for chunk in span.chunks:
                if chunk.per_channel is None:
                    known = False
                    continue
                for cid, (n, lo, hi) in chunk.per_channel.items():
                    if not n:
                        continue
                    row = out.setdefault(self.topic_of.get(cid, f'channel {cid}'),
                                         [0, lo, hi])
                    row[0] += n
                    row[1], row[2] = min(row[1], lo), max(row[2], hi)
        return out, known


@dataclass
class RepairReport:
    """Outcome of :func:`repair_bag` (``str()`` gives the lines ``auv-servo bag repair``
    prints)."""

    bag: Path
    out_dir: Path
    files: list[FileRepair]
    metadata_repaired: bool = False
    metadata_written: bool = False
    metadata_original: Path | None = None

    @property
    def was_complete(self) -> bool:
        """Nothing needed repairing (every file and ``metadata.yaml`` read cleanly)."""
        return not self.metadata_repaired and not any(f.repaired for f in self.files)

    @property
    def messages_recovered(self) -> int:
        """Messages the repaired bag holds."""
        return sum(f.messages_kept for f in self.files)

    @property
    def topic_counts(self) -> dict[str, int]:
        """Messages kept per topic."""
        out: dict[str, int] = {}
        for f in self.files:
            for t, n in f.topic_counts.items():
                out[t] = out.get(t, 0) + n
        return out

    @property
    def mcap_path(self) -> Path:
        """The (first) repaired ``.mcap`` file."""
        return self.out_dir / self.files[0].name

    @property
    def bytes_discarded(self) -> int:
        """Bytes of the input in skipped (damaged or cut) ranges."""
        return sum(s.end - s.start for f in self.files for s in f.skipped)

    @property
    def problem(self) -> str:
        """The first damage found ('' for an intact bag)."""
        return next((f.problem for f in self.files if f.problem), '')

    def dropped_by_topic(self) -> dict[str, tuple[int, int, int]]:
        """Messages dropped per topic: (count, first, last log time [ns]), over all files."""
        out: dict[str, list[int]] = {}
        for f in self.files:
            for t, (n, lo, hi) in f.dropped()[0].items():
                row = out.setdefault(t, [0, lo, hi])
                row[0] += n
                row[1], row[2] = min(row[1], lo), max(row[2], hi)
        return {t: (r[0], r[1], r[2]) for t, r in sorted(out.items())}

    @property
    def dropped_known(self) -> bool:
        """Whether :meth:`dropped_by_topic` is every dropped message."""
        return all(f.dropped()[1] for f in self.files)

    @property
    def messages_dropped(self) -> int:
        """Messages known to be dropped (all of them if :attr:`dropped_known`)."""
        return sum(n for n, _, _ in self.dropped_by_topic().values())

    def lines(self) -> list[str]:
        """The report, one line each."""
        kept = self.messages_recovered
        if self.was_complete:
            return [f'{self.bag}: nothing to repair ({kept} messages, every file reads '
                    'cleanly)' + (f'; copied to {self.out_dir}' if self.metadata_written
                                  else '')]
        dropped = self.messages_dropped
        head = f'{self.bag}: repaired, {kept} messages kept'
        if self.dropped_known:
            head += f' of {kept + dropped} ({dropped} dropped)'
        else:
            head += (f', {dropped} known dropped' if dropped else '') + \
                ' (a lost chunk of unknown size: see below)'
        out = [head]
        t_ref = self._start_ns()
        for f in self.files:
            if not f.repaired:
                out.append(f'  {f.name}: intact, {f.messages_kept} messages')
                continue
            where = f'; the original is kept as {f.original.name}' if f.original else ''
            what = (f'{len(f.skipped)} damaged range{"s" * (len(f.skipped) > 1)} skipped'
                    if f.skipped else f.problem or 'incomplete')
            out.append(f'  {f.name}: {what}; {f.bytes_before} -> {f.bytes_after} bytes{where}')
            for span in f.skipped:
                out.append(f'    skipped bytes {span.start}-{span.end} ({span.reason}):')
                out.extend('      ' + line for line in _span_lines(span, f, t_ref))
        if self.metadata_written:
            kept_meta = (f'; the old one is kept as {self.metadata_original.name}'
                         if self.metadata_original else '')
            out.append(f'  metadata.yaml written ({kept} messages, {len(self.topic_counts)} '
                       f'topics){kept_meta}')
        out.append(f'  kept per topic (in {self.out_dir}):')
        out.extend(f'    {t}: {n}' for t, n in sorted(self.topic_counts.items()))
        return out

    def _start_ns(self) -> int:
        times = [f.start_ns for f in self.files if f.start_ns is not None]
        times += [c.start_ns for f in self.files for s in f.skipped for c in s.chunks]
        return min(times) if times else 0

    def __str__(self) -> str:
        return '\n'.join(self.lines())


def _time_s(ns: int) -> str:
    """Log time [ns] as seconds with 3 decimals (integer arithmetic: exact for epoch times)."""
    ms = (ns + 500_000) // 1_000_000
    sign = '-' if ms < 0 else ''
    return f'{sign}{abs(ms) // 1000}.{abs(ms) % 1000:03d}'


def _range_s(lo: int, hi: int, t_ref: int) -> str:
    return (f'log time {_time_s(lo)}-{_time_s(hi)} s ({_time_s(lo - t_ref)}-'
            f'{_time_s(hi - t_ref)} s into the bag)')


def _span_lines(span: SkippedSpan, f: FileRepair, t_ref: int) -> list[str]:
    out = []
    for chunk in span.chunks:
        if chunk.per_channel is None:
            out.append(f'a chunk of {_range_s(chunk.start_ns, chunk.end_ns, t_ref)}: message '
                       'count unknown (its index is lost or was never written)')
            continue
        for cid, (n, lo, hi) in sorted(chunk.per_channel.items(),
                                       key=lambda kv: f.topic_of.get(kv[0], '')):
            if n:
                out.append(f'{f.topic_of.get(cid, f"channel {cid}")}: {n} messages, '
                           f'{_range_s(lo, hi, t_ref)}')
    if not span.complete and not out:
        after, before = span.prev_ns, span.next_ns
        parts = [] if after is None else [f'after log time {_time_s(after)} s']
        parts += [] if before is None else [f'before log time {_time_s(before)} s']
        bound = ' and '.join(parts)
        out.append('what these bytes held is unknown (no index)' +
                   (f'; messages lost lie {bound}' if bound else ''))
    elif not out:
        out.append('no messages lost (no chunk in these bytes)')
    return out


def repair_bag(path: str | os.PathLike[str], *, out: str | os.PathLike[str] | None = None,
               overwrite: bool = False) -> RepairReport:
    """Repair a damaged or truncated bag; never deletes or changes the original data.

    Every message of every intact chunk is kept (see the module docstring). In place, a
    damaged ``.mcap`` is rewritten and its original kept beside it as ``<name>.damaged``
    (``metadata.yaml``, when rewritten, likewise); intact files are left as they are, and a
    bag that reads cleanly is not touched at all. With ``out`` the repaired bag is written
    to that folder (intact files copied) and the input is only read.

    Parameters
    ----------
    path
        Bag folder (one or several ``.mcap`` files, with or without ``metadata.yaml``) or a
        ``.mcap`` file.
    out
        Folder for the repaired bag (must not exist or be empty, see ``overwrite``).
    overwrite
        Replace an existing bag in ``out``.

    Raises
    ------
    BagError
        Input missing, not MCAP or without a readable MCAP header; ``out`` refused.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    bag_dir, files, meta_ok = _bag_files(p)
    out_dir = bag_dir if out is None else Path(out)
    if out is not None:
        if out_dir.exists() and out_dir.resolve() == bag_dir.resolve():
            raise BagError(f'--out {out_dir} is the folder of the bag itself (leave --out '
                           'out to repair in place, keeping the original as *.damaged)')
        if not overwrite:
            _check_out(out_dir, overwrite=False)
    plans = [_scan_file(f) for f in files]
    report = RepairReport(p, out_dir, [plan[1] for plan in plans], metadata_repaired=not meta_ok)
    if report.was_complete and out is None:
        return report
    if out is not None:
        _check_out(out_dir, overwrite=overwrite)
        out_dir.mkdir(parents=True, exist_ok=True)
    else:
        old_meta = bag_dir / 'metadata.yaml'
        if old_meta.exists():
            report.metadata_original = _aside(old_meta)
            os.rename(old_meta, report.metadata_original)
    for (f, rep, scan) in plans:
        if rep.repaired:
            rep.original = _rewrite(f, scan, out_dir, in_place=out is None)
            rep.bytes_after = (out_dir / f.name).stat().st_size
        elif out is not None:
            shutil.copyfile(f, out_dir / f.name)
    if out is None:
        (bag_dir / RESERVE_NAME).unlink(missing_ok=True)   # left by a killed writer
    write_metadata_yaml(out_dir, _bag_metadata([(f.name, scan) for f, _, scan in plans]))
    report.metadata_written = True
    return report


def _check_out(out_dir: Path, *, overwrite: bool) -> None:
    try:
        prepare_bag_dir(out_dir, overwrite=overwrite)
    except BagError as exc:
        raise BagError(f'--out: {exc}') from None


def _natural(p: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r'(\d+)', p.name)]


def _bag_files(p: Path) -> tuple[Path, list[Path], bool]:
    """(bag folder, its .mcap files in bag order, whether its metadata.yaml is valid and
    lists exactly them)."""
    if p.is_file():
        listed = _listed(p.parent)
        if listed and [f.name for f in listed] != [p.name] and p in listed:
            raise BagError(f'{p} is one of {len(listed)} files of the split bag {p.parent}: '
                           f'repair the folder (auv-servo bag repair {p.parent})')
        return p.parent, [p], listed == [p]
    listed = _listed(p)
    if listed:
        return p, listed, True
    files = sorted(p.glob('*.mcap'), key=_natural)
    if not files:
        raise BagError(f'{p} contains no .mcap file to repair')
    return p, files, False


def _listed(bag_dir: Path) -> list[Path] | None:
    """The files a valid ``metadata.yaml`` of ``bag_dir`` lists (all present), else None."""
    if not (bag_dir / 'metadata.yaml').is_file():
        return None
    try:
        _, files, info = resolve_bag(bag_dir)
    except BagError:
        return None
    return files if info is not None and files else None


def _scan_file(f: Path) -> tuple[Path, FileRepair, McapScan]:
    """One tolerant scan of ``f`` (the one data read) and what it needs."""
    try:
        summary = read_summary(f)
    except BagError:
        summary = None
    scan = scan_mcap(f, strict=False, fallback=summary)
    if not scan.profile and scan.problem:
        raise BagError(f'{f} cannot be repaired: {scan.problem}')
    infos = topic_infos(scan)
    problem = scan.problem or scan.strict_problem
    if not problem and not scan.complete:
        problem = 'summary missing'
    if not problem:
        try:
            check_rosbag2_metadata(f, scan, infos)
        except BagError as exc:
            problem = str(exc)
    size = f.stat().st_size
    rep = FileRepair(f.name, bool(problem), len(scan.messages),
                     {k: v.message_count for k, v in infos.items()}, size, size, problem,
                     list(scan.skipped), {cid: ch.topic for cid, ch in scan.channels.items()},
                     start_ns=scan.log_start, end_ns=scan.log_end)
    if summary is not None:
        for cid, ch in summary.channels.items():
            rep.topic_of.setdefault(cid, ch.topic)
    return f, rep, scan


def _aside(path: Path) -> Path:
    """A free name beside ``path`` for keeping it: ``<name>.damaged`` (``.2``, ... if
    taken)."""
    cand, n = path.with_name(path.name + DAMAGED_SUFFIX), 2
    while cand.exists() or cand.is_symlink():
        cand, n = path.with_name(f'{path.name}{DAMAGED_SUFFIX}.{n}'), n + 1
    return cand


def _rewrite(f: Path, scan: McapScan, out_dir: Path, *, in_place: bool) -> Path | None:
    """Write the scanned messages of ``f`` as a complete file ``out_dir/f.name``; in place,
    keep the original beside it and return where."""
    tmp_name = f.name + '.repair-tmp'
    (out_dir / tmp_name).unlink(missing_ok=True)
    writer = Rosbag2Writer(out_dir, file_name=tmp_name, exist_ok=True, listed_name=f.name,
                           flush_period_s=1e9, flush_log_period_s=None, flush_bytes=None,
                           reserve_bytes=0)
    try:
        for cid, ch in sorted(scan.channels.items()):
            sch = scan.schemas.get(ch.schema_id)
            type_name = sch.name if sch else 'unknown/msg/Unknown'
            writer.add_topic(ch.topic, type_name,
                             schema_text=sch.data.decode('utf-8', 'replace') if sch else '',
                             qos_profiles_yaml=ch.metadata.get('offered_qos_profiles', ''),
                             type_hash=ch.metadata.get('topic_type_hash', ''))
        topic_of = {cid: ch.topic for cid, ch in scan.channels.items()}
        for m in scan.messages:
            writer.write(topic_of[m.channel_id], m.data, m.log_time, m.publish_time,
                         m.sequence)
        writer.close()
    except BaseException:
        writer.abort()
        (out_dir / tmp_name).unlink(missing_ok=True)
        raise
    original = None
    if in_place:
        original = _aside(f)
        os.rename(f, original)
    os.replace(out_dir / tmp_name, out_dir / f.name)
    return original


def _bag_metadata(files: list[tuple[str, McapScan]]) -> dict[str, Any]:
    """``metadata.yaml`` of the repaired bag: its files in order, the kept messages."""
    topics: dict[str, TopicInfo] = {}
    entries = []
    start = end = None
    for name, scan in files:
        for t, info in topic_infos(scan).items():
            if t in topics:
                topics[t].message_count += info.message_count
            else:
                topics[t] = info
        n = sum(scan.counts.values())
        lo, hi = scan.log_start, scan.log_end
        entries.append({'path': name, 'starting_time': {'nanoseconds_since_epoch': lo or 0},
                        'duration': {'nanoseconds': (hi - lo) if lo is not None
                                     and hi is not None else 0},
                        'message_count': n})
        if lo is not None and hi is not None:
            start = lo if start is None else min(start, lo)
            end = hi if end is None else max(end, hi)
    meta = bag_metadata_dict(
        topics=[(t.name, t.type_name, t.offered_qos_profiles, t.type_hash, t.message_count)
                for t in topics.values()],
        start_ns=start or 0, duration_ns=(end - start) if start is not None and end is not None
        else 0, message_count=sum(t.message_count for t in topics.values()),
        file_name=files[0][0], compression='zstd')
    meta['relative_file_paths'] = [name for name, _ in files]
    meta['files'] = entries
    return meta
