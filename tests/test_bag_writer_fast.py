"""The fast MCAP message path (``auv_msgs_util.mcap_chunks.FastWriter``) writes the bytes the
stock ``mcap`` writer writes: same chunks, message indexes, statistics and summary."""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from auv_msgs_util.rosbag2_mcap import Rosbag2Writer, iter_messages

pytestmark = pytest.mark.pure


def _write(folder: Path, stock: bool, compression: str) -> bytes:
    rng = random.Random(7)
    with Rosbag2Writer(folder, name='bag', compression=compression, chunk_size=4096,
                       flush_log_period_s=0.5, flush_bytes=20_000, flush_period_s=1e9,
                       stock_mcap=stock) as w:
        w.add_topic('/a', 'sensor_msgs/msg/Range', schema_text='float32 range')
        w.add_topic('/b', 'std_msgs/msg/String', schema_text='string data')
        t = 1_000
        for i in range(3000):
            t += rng.randrange(0, 3_000_000)
            jitter = rng.randrange(-2_000_000, 1)          # log times a little out of order
            topic = '/a' if rng.random() < 0.7 else '/b'
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(4, 200)))
            w.write(topic, data, t + jitter, None if i % 3 else t - 5, sequence=i)
            if i == 1500:
                w.add_topic('/c', 'std_msgs/msg/String', schema_text='string data')
            if i > 1500 and i % 7 == 0:
                w.write('/c', b'\0\1\0\0c', t)
        w.flush()
        w.write('/a', b'\0\1\0\0last', t + 1)
    return (folder / 'bag_0.mcap').read_bytes() + (folder / 'metadata.yaml').read_bytes()


@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_fast_message_path_writes_the_stock_writers_bytes(tmp_path: Path,
                                                           compression: str) -> None:
    fast = _write(tmp_path / 'fast', False, compression)
    stock = _write(tmp_path / 'stock', True, compression)
    assert fast == stock
    messages = list(iter_messages(tmp_path / 'fast'))
    assert len(messages) == 3000 + sum(1 for i in range(1501, 3000) if i % 7 == 0) + 1
