"""The bag modules: public API only, streamed reading with bounded memory, one read per command.

Memory is asserted on a deterministic proxy (the messages a stream holds at once,
:attr:`~auv_msgs_util.bag_reader.MessageStream.max_held`), reads by counting the memory
mappings of the input file (every data read of :mod:`auv_msgs_util.mcap_scan` maps the file;
the summary read does not), never on RSS or wall time.
"""

from __future__ import annotations

import ast
import os
import random
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest
from mcap.writer import Writer
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Range

import auv_msgs_util
from auv_msgs_util import mcap_scan
from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import iter_messages, open_bag, read_bag_info
from auv_msgs_util.bag_repair import repair_bag
from auv_msgs_util.bag_writer import Rosbag2Writer
from auv_plant_sim import cli

T0 = 1_700_000_000_000_000_000  # a fixed epoch time [ns]
PKG = Path(auv_msgs_util.__file__).parent
BAG_MODULES = ('bag_common', 'bag_qos', 'bag_msgdefs', 'bag_writer', 'mcap_scan', 'mcap_records',
               'bag_reader', 'bag_repair', 'mcap_finish', 'mcap_chunks', 'cdr', 'rosbag2_mcap')


def _payload(i: int) -> bytes:
    return b'\0\1\0\0' + i.to_bytes(4, 'little') + bytes(8)


def _write_raw(bag: Path, times: list[int], chunk_size: int = 4096) -> None:
    with Rosbag2Writer(bag, chunk_size=chunk_size, flush_period_s=1e9,
                       flush_log_period_s=None, flush_bytes=None) as w:
        w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
        for i, t in enumerate(times):
            w.write('/x', _payload(i), T0 + t, T0 + t)


def _largest_chunk(bag: Path) -> int:
    """Messages in the largest chunk of the bag's one file."""
    (f,) = bag.glob('*.mcap')
    most, seen = 0, 0
    for scan in mcap_scan.iter_scan(f, strict=True, want_data=False):
        most = max(most, len(scan.messages) - seen)
        seen = len(scan.messages)
    return most


@pytest.mark.pure
@pytest.mark.parametrize('disorder', [0, 50])
def test_iter_messages_holds_about_one_chunk_whatever_the_bag_size(tmp_path, disorder) -> None:
    """20,000 messages in ~100 chunks: the stream holds at most ~one chunk's messages, in
    order (``disorder``: log times jittered by up to 50 positions, as out-of-order arrivals)."""
    n = 20_000
    rng = random.Random(7)
    times = [i * 1000 + rng.randint(0, disorder) * 1000 for i in range(n)]
    bag = tmp_path / 'big'
    _write_raw(bag, times)
    per_chunk = _largest_chunk(bag)
    stream = iter_messages(bag)
    got = [(m.log_time_ns, int.from_bytes(m.data[4:8], 'little')) for m in stream]
    assert got == sorted((T0 + t, i) for i, t in enumerate(times))
    assert 20 < per_chunk < n // 50
    assert stream.max_held <= 2 * per_chunk, (stream.max_held, per_chunk)
    assert stream.held == 0


@pytest.mark.pure
def test_a_stream_without_order_information_still_sorts(tmp_path) -> None:
    """Reversed log times (every chunk overlaps every later one): still correct order."""
    bag = tmp_path / 'rev'
    _write_raw(bag, list(range(3000, 0, -1)))
    stream = iter_messages(bag)
    assert [m.log_time_ns for m in stream] == [T0 + t for t in range(1, 3001)]
    assert stream.max_held == 3000          # nothing can be returned before the last chunk


@pytest.mark.pure
def test_a_bit_flip_mid_bag_raises_during_the_stream_after_a_clean_prefix(tmp_path) -> None:
    bag = tmp_path / 'b'
    _write_raw(bag, [i * 1000 for i in range(5000)])
    (f,) = bag.glob('*.mcap')
    summary = mcap_scan.read_summary(f)
    assert summary is not None and len(summary.chunk_indexes) > 4
    ci = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data = bytearray(f.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length - 12] ^= 0x10   # in the compressed payload
    f.write_bytes(bytes(data))
    stream = iter_messages(bag)                    # the summary is intact
    seen = []
    with pytest.raises(BagError) as err:
        for m in stream:
            seen.append(int.from_bytes(m.data[4:8], 'little'))
    assert '\n' not in str(err.value) and 'corrupt' in str(err.value)
    assert 0 < len(seen) < 5000 and seen == list(range(len(seen)))


@pytest.mark.pure
def test_damage_outside_the_chunks_stops_the_stream_before_its_last_chunk(tmp_path) -> None:
    """A flip in a message index (covered only by the data-section CRC, checked after the
    last chunk): the last chunk's messages are never returned."""
    bag = tmp_path / 'b'
    _write_raw(bag, [i * 1000 for i in range(2000)])
    (f,) = bag.glob('*.mcap')
    summary = mcap_scan.read_summary(f)
    assert summary is not None
    ci = summary.chunk_indexes[0]
    data = bytearray(f.read_bytes())
    data[ci.chunk_start_offset + ci.chunk_length + 20] ^= 0x01      # its message index
    f.write_bytes(bytes(data))
    seen = 0
    with pytest.raises(BagError, match='data section CRC'):
        for _ in iter_messages(bag):
            seen += 1
    assert 0 < seen < 2000


@pytest.mark.pure
def test_open_bag_refuses_a_bag_without_summary_in_one_line(tmp_path) -> None:
    bag = tmp_path / 'b'
    _write_raw(bag, [i * 1000 for i in range(500)])
    (f,) = bag.glob('*.mcap')
    f.write_bytes(f.read_bytes()[:-100])
    with pytest.raises(BagError, match='repair') as err:
        open_bag(bag)
    assert '\n' not in str(err.value)


@pytest.mark.pure
def test_open_bag_info_equals_the_full_validation(tmp_path) -> None:
    bag = tmp_path / 'b'
    with Rosbag2Writer(bag, chunk_size=512) as w:
        w.add_topic('/sonar/range', 'sensor_msgs/msg/Range')
        w.add_topic('/empty', 'sensor_msgs/msg/Range')
        for i in range(300):
            m = Range()
            m.range = 0.1 * i
            w.write('/sonar/range', serialize_message(m), T0 + (i * 7919) % 1000 * 1000)
    assert open_bag(bag).info == read_bag_info(bag)


def _count_reads(monkeypatch) -> Counter:
    """Count the data reads (memory mappings) per file name."""
    reads: Counter = Counter()
    real = mcap_scan.mmap.mmap

    def counting(fileno: int, *a, **k):
        reads[Path(os.readlink(f'/proc/self/fd/{fileno}')).name] += 1
        return real(fileno, *a, **k)

    monkeypatch.setattr(mcap_scan.mmap, 'mmap', counting)
    return reads


def _sonar_bag(bag: Path, n: int = 400) -> Path:
    with Rosbag2Writer(bag, chunk_size=2048) as w:
        w.add_topic('/sonar/range', 'sensor_msgs/msg/Range')
        for i in range(n):
            m = Range()
            m.header.stamp.sec, m.header.stamp.nanosec = 100 + i // 10, (i % 10) * 100_000_000
            m.header.frame_id = 'sonar'
            m.min_range, m.max_range, m.range = 0.5, 30.0, 10.0 + 0.01 * i
            w.write('/sonar/range', serialize_message(m), T0 + i * 100_000_000)
    return bag


@pytest.mark.pure
def test_each_command_reads_the_bag_once(tmp_path, monkeypatch, capsys) -> None:
    bag = _sonar_bag(tmp_path / 'b')
    reads = _count_reads(monkeypatch)
    assert cli.main(['reestimate', str(bag), '--out', str(tmp_path / 're')]) == 0
    assert reads['b_0.mcap'] == 1, reads
    reads.clear()
    assert cli.main(['bag', 'repair', str(bag)]) == 0          # complete: nothing to do
    assert reads['b_0.mcap'] == 1, reads
    (f,) = bag.glob('*.mcap')
    f.write_bytes(f.read_bytes()[:-300])                      # a killed writer's prefix
    reads.clear()
    assert cli.main(['bag', 'repair', str(bag)]) == 0
    assert reads['b_0.mcap'] == 1, reads
    assert 'repaired' in capsys.readouterr().out
    reads.clear()
    assert cli.main(['bag', 'info', str(bag)]) == 0
    assert reads['b_0.mcap'] == 1, reads


@pytest.mark.graph
def test_play_reads_the_bag_once(tmp_path, monkeypatch) -> None:
    from auv_msgs_util import player
    bag = _sonar_bag(tmp_path / 'p', n=50)
    reads = _count_reads(monkeypatch)
    assert player.main([str(bag), '--rate', '0', '--delay', '0']) == 0
    assert reads['p_0.mcap'] == 1, reads


@pytest.mark.pure
def test_repair_of_a_complete_bag_the_strict_reader_refuses_rewrites_it(tmp_path) -> None:
    """One tolerant scan must see what only the strict reader rejects (here: profile)."""
    bag = tmp_path / 'b'
    bag.mkdir()
    f = bag / 'b_0.mcap'
    with open(f, 'wb') as fh:
        w = Writer(fh)
        w.start(profile='', library='test')
        sid = w.register_schema('std_msgs/msg/String', 'ros2msg', b'string data')
        cid = w.register_channel('/x', 'cdr', sid)
        for i in range(10):
            w.add_message(cid, T0 + i, _payload(i), T0 + i)
        w.finish()
    with pytest.raises(BagError, match='profile'):
        read_bag_info(bag)
    report = repair_bag(bag)
    assert not report.was_complete and report.messages_recovered == 10
    info = read_bag_info(bag)
    assert info.profile == 'ros2' and info.message_count == 10


def _imports(path: Path) -> list[tuple[str, str]]:
    tree = ast.parse(path.read_text(encoding='utf-8'))
    return [(node.module or '', alias.name) for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) for alias in node.names]


def _private_module_attributes(path: Path, src: Path) -> list[str]:
    """``module._name`` uses in ``path`` of a project module bound by ``from auv_x import
    module`` or ``import auv_x.module as module``."""
    tree = ast.parse(path.read_text(encoding='utf-8'))
    modules = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or '').startswith('auv_'):
            pkg = (node.module or '').split('.')[0]
            modules |= {a.asname or a.name for a in node.names
                        if (src / pkg / pkg / f'{a.name}.py').exists()}
        elif isinstance(node, ast.Import):
            modules |= {a.asname for a in node.names if a.name.startswith('auv_') and a.asname}
    return [f'{node.value.id}.{node.attr}' for node in ast.walk(tree)
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
            and node.value.id in modules and node.attr.startswith('_')
            and not node.attr.startswith('__')]


@pytest.mark.pure
def test_no_module_imports_another_modules_private_names() -> None:
    src = PKG.parents[1]
    offenders = [(str(p.relative_to(src)), mod, name)
                 for p in src.glob('*/*/*.py') for mod, name in _imports(p)
                 if mod.startswith('auv_') and name.startswith('_')]
    offenders += [(str(p.relative_to(src)), use, '')
                  for p in src.glob('*/*/*.py') for use in _private_module_attributes(p, src)]
    assert offenders == []


@pytest.mark.pure
def test_no_module_under_src_is_over_600_lines() -> None:
    """Issue 8: a module over ~600 lines is split by concern (public names between parts)."""
    src = PKG.parents[1]
    sizes = {str(p.relative_to(src)): len(p.read_text(encoding='utf-8').splitlines())
             for p in src.glob('*/*/*.py')}
    assert {k: n for k, n in sizes.items() if n > 600} == {}


@pytest.mark.process
def test_bag_modules_are_small_and_import_no_rclpy() -> None:
    sizes = {m: len((PKG / f'{m}.py').read_text().splitlines()) for m in BAG_MODULES}
    assert max(sizes.values()) <= 600, sizes
    code = ('import sys\n' + ''.join(f'import auv_msgs_util.{m}\n' for m in BAG_MODULES)
            + 'print("rclpy" in sys.modules)')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == 'False'
