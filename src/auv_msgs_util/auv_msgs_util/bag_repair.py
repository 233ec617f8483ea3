"""Repair a bag whose writer died (e.g. SIGKILL) before writing its summary.

One tolerant scan of the file tells whether the strict reader would accept it (then only a
missing or garbage ``metadata.yaml`` is rewritten) and recovers the intact messages otherwise.
Completing a prefix in place after a full disk is :mod:`auv_msgs_util.mcap_finish`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import TopicInfo, check_rosbag2_metadata, resolve_bag, topic_infos
from auv_msgs_util.bag_writer import (RESERVE_NAME, Rosbag2Writer, bag_metadata_dict,
                                      write_metadata_yaml)
from auv_msgs_util.mcap_scan import McapScan, scan_mcap

__all__ = ['RepairReport', 'repair_bag']


@dataclass
class RepairReport:
    """Outcome of :func:`repair_bag`."""

    mcap_path: Path
    was_complete: bool
    messages_recovered: int
    topic_counts: dict[str, int]
    bytes_discarded: int
    problem: str

    def __str__(self) -> str:
        state = 'already complete' if self.was_complete else 'repaired'
        extra = f' (discarded {self.bytes_discarded} bytes: {self.problem})' \
            if self.bytes_discarded else ''
        return f'{self.mcap_path}: {state}, {self.messages_recovered} messages{extra}'


def repair_bag(path: str | os.PathLike[str]) -> RepairReport:
    """Complete a bag whose writer died (e.g. SIGKILL) before writing its summary.

    Recovers every message from the intact records (a truncated or damaged trailing
    chunk is dropped), rewrites a complete MCAP (summary, statistics, ``rosbag2``
    metadata record) in place and writes ``metadata.yaml``.

    Parameters
    ----------
    path
        Bag folder (with or without ``metadata.yaml``) or a ``.mcap`` file.

    Raises
    ------
    BagError
        Input missing, not MCAP, or without a readable MCAP header.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_dir():
        files = sorted(p.glob('*.mcap'))
        if len(files) != 1:
            raise BagError(f'{p} must contain exactly one .mcap file to repair, '
                           f'found {len(files)}')
        mcap_path, bag_dir = files[0], p
    else:
        mcap_path, bag_dir = p, p.parent
    scan = scan_mcap(mcap_path, strict=False)    # the one read of the bag
    if not scan.profile and scan.problem:
        raise BagError(f'{mcap_path} cannot be repaired: {scan.problem}')
    size = mcap_path.stat().st_size
    if scan.complete and not scan.problem and not scan.strict_problem:
        infos = topic_infos(scan)
        try:
            check_rosbag2_metadata(mcap_path, scan, infos)
            strict_ok = True          # what read_bag_info(mcap_path) would accept
        except BagError:
            strict_ok = False
        if strict_ok:
            meta_ok = (bag_dir / 'metadata.yaml').is_file()
            if meta_ok:
                try:
                    resolve_bag(bag_dir)        # a garbage metadata.yaml is rewritten too
                except BagError:
                    meta_ok = False
            if not meta_ok:
                write_metadata_yaml(bag_dir, _metadata_from_scan(scan, infos, mcap_path.name))
            return RepairReport(mcap_path, True, len(scan.messages),
                                {k: v.message_count for k, v in infos.items()}, 0, '')
    tmp_name = mcap_path.name + '.repair-tmp'
    (bag_dir / tmp_name).unlink(missing_ok=True)
    writer = Rosbag2Writer(bag_dir, file_name=tmp_name, exist_ok=True,
                           listed_name=mcap_path.name, flush_period_s=1e9,
                           flush_log_period_s=None, flush_bytes=None, reserve_bytes=0)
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
        (bag_dir / tmp_name).unlink(missing_ok=True)
        raise
    os.replace(bag_dir / tmp_name, mcap_path)
    (bag_dir / RESERVE_NAME).unlink(missing_ok=True)   # left by a killed writer
    counts = writer.message_counts()
    return RepairReport(mcap_path, False, len(scan.messages), counts,
                        size - scan.good_offset, scan.problem or 'summary missing')


def _metadata_from_scan(scan: McapScan, infos: Mapping[str, TopicInfo], file_name: str) \
        -> dict[str, Any]:
    times = [m.log_time for m in scan.messages]
    start = min(times) if times else 0
    end = max(times) if times else 0
    return bag_metadata_dict(
        topics=[(t.name, t.type_name, t.offered_qos_profiles, t.type_hash, t.message_count)
                for t in infos.values()],
        start_ns=start, duration_ns=end - start, message_count=len(times),
        file_name=file_name, compression='zstd')
