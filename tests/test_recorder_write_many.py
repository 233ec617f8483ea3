"""Rosbag2Writer.write_many: the records and statistics of one write() per message."""

from __future__ import annotations

from pathlib import Path

import pytest
from mcap.reader import make_reader

from auv_msgs_util.bag_writer import Rosbag2Writer
from auv_msgs_util.rosbag2_mcap import BagError

pytestmark = pytest.mark.pure


def _messages(bag: Path) -> tuple[list[tuple[str, int, int, bytes]], object]:
    [path] = bag.glob('*.mcap')
    with open(path, 'rb') as f:
        reader = make_reader(f)
        got = [(ch.topic, m.log_time, m.publish_time, bytes(m.data))
               for _, ch, m in reader.iter_messages(log_time_order=False)]
        stats = reader.get_summary().statistics
    return got, stats


@pytest.mark.parametrize('chunk_bytes', [None, 64])
def test_write_many_gives_the_messages_of_one_write_each(tmp_path, chunk_bytes):
    """Batches at one log time each, with chunks ending mid-batch (a 64-byte chunk limit) or
    not: the same messages in the same order, the same statistics."""
    batches = [(t * 50_000_000, [(bytes([i, t]) * (3 + i), 1000 + 10 * t + i)
                                 for i in range(5)]) for t in range(4)]
    kwargs = {} if chunk_bytes is None else {'chunk_size': chunk_bytes}
    one, many = tmp_path / 'one', tmp_path / 'many'
    for bag, batched in ((one, False), (many, True)):
        writer = Rosbag2Writer(bag, compression='none', **kwargs)
        writer.add_topic('/a', 'std_msgs/msg/String', schema_text='string data')
        for log_ns, items in batches:
            if batched:
                writer.write_many('/a', items, log_ns)
            else:
                for data, publish_ns in items:
                    writer.write('/a', data, log_ns, publish_ns)
        writer.close()
    got_one, stats_one = _messages(one)
    got_many, stats_many = _messages(many)
    assert got_many == got_one and len(got_one) == 20
    assert stats_many == stats_one


def test_write_many_refuses_an_unknown_topic(tmp_path):
    writer = Rosbag2Writer(tmp_path / 'bag')
    with pytest.raises(BagError, match="'/nope' was not added"):
        writer.write_many('/nope', [(b'x', 1)], 1)
    writer.close()
