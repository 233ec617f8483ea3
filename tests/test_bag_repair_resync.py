"""``auv-servo bag repair`` resynchronises past damage, keeps every intact message and the
original, and every command that opens a damaged bag tells how to repair it.

The bags are written with the project's own writer, one chunk per :meth:`Rosbag2Writer.flush`
of ``PER_CHUNK`` messages, so what a damaged chunk holds is known from how the bag was written:
chunk k holds messages ``k*30 .. k*30+29`` at log time ``T0 + i ms``; the message ``i`` goes
to ``/b`` when ``i % 3 == 0`` (10 a chunk) and to ``/a`` otherwise (20 a chunk).
"""

from __future__ import annotations

import random
import shutil
import struct
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.rosbag2 import Reader

from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import iter_messages, read_bag_info
from auv_msgs_util.bag_repair import repair_bag
from auv_msgs_util.bag_writer import Rosbag2Writer
from auv_plant_sim import cli

T0 = 1_700_000_000_000_000_000  # a fixed epoch time [ns]
MS = 1_000_000
PER_CHUNK = 30
N_CHUNKS = 12


def _topic(i: int) -> str:
    return '/b' if i % 3 == 0 else '/a'


def _cdr_string(text: str) -> bytes:
    raw = text.encode() + b'\0'
    return b'\0\1\0\0' + struct.pack('<I', len(raw)) + raw


def _payload(i: int, rng: random.Random) -> bytes:
    return _cdr_string(f'msg {i} ' + ''.join(rng.choice('abcdef0123456789') for _ in range(40)))


def _write_bag(bag: Path, *, file_name: str | None = None, first: int = 0,
               n_chunks: int = N_CHUNKS) -> list[tuple[str, int, bytes]]:
    """A bag of ``n_chunks`` chunks of ``PER_CHUNK`` messages; returns (topic, log time, data)
    of every message in file order."""
    rng = random.Random(first + 7)
    rows = []
    with Rosbag2Writer(bag, file_name=file_name, exist_ok=file_name is not None,
                       chunk_size=1 << 20, flush_period_s=1e9, flush_log_period_s=None,
                       flush_bytes=None) as w:
        w.add_topic('/a', 'std_msgs/msg/String', schema_text='string data')
        w.add_topic('/b', 'std_msgs/msg/String', schema_text='string data')
        for k in range(n_chunks):
            for j in range(PER_CHUNK):
                i = first + k * PER_CHUNK + j
                row = (_topic(i), T0 + i * MS, _payload(i, rng))
                w.write(row[0], row[2], row[1])
                rows.append(row)
            w.flush()
    return rows


def _chunks(f: Path) -> list:
    """Chunk indexes of a complete file, in file order (read with the mcap library)."""
    with open(f, 'rb') as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)


def _flip_in_chunk_data(f: Path, k: int) -> bytes:
    """Flip one byte in the middle of chunk k's compressed data; return the damaged bytes."""
    ci = _chunks(f)[k]
    assert len(_chunks(f)) == N_CHUNKS
    payload = ci.chunk_start_offset + 9 + 8 + 8 + 8 + 4 + 4 + len(ci.compression) + 8
    data = bytearray(f.read_bytes())
    data[payload + ci.compressed_size // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    return bytes(data)


def _damaged_bag(tmp_path: Path, k: int) -> tuple[Path, Path, list, bytes]:
    """A one-file bag ``tmp_path/bag`` (:func:`_write_bag`) with chunk k damaged: the bag,
    its file, the rows written and the damaged file's bytes."""
    bag = tmp_path / 'bag'
    rows = _write_bag(bag)
    (f,) = bag.glob('*.mcap')
    return bag, f, rows, _flip_in_chunk_data(f, k)


def _kept(rows: list, dropped_chunk: int, first: int = 0) -> list:
    lo, hi = first + dropped_chunk * PER_CHUNK, first + (dropped_chunk + 1) * PER_CHUNK
    return [r for r in rows if not lo * MS <= r[1] - T0 < hi * MS]


def _read_ours(bag: Path) -> list:
    return [(m.topic, m.log_time_ns, m.data) for m in iter_messages(bag)]


def _read_independent(bag: Path) -> tuple[list, list]:
    mcaps = sorted(bag.glob('*.mcap'))
    by_mcap = [(m.channel.topic, m.log_time_ns, m.ros_msg.data)
               for f in mcaps for m in read_ros2_messages(f)]
    with Reader(bag) as reader:
        by_rosbags = [(c.topic, t, raw) for c, t, raw in reader.messages()]
    return by_mcap, by_rosbags


def _text(row_data: bytes) -> str:
    return row_data[8:-1].decode()


def _check_readers(bag: Path, expected: list) -> None:
    assert _read_ours(bag) == sorted(expected, key=lambda r: r[1])
    by_mcap, by_rosbags = _read_independent(bag)
    assert by_mcap == [(t, ts, _text(d)) for t, ts, d in sorted(expected, key=lambda r: r[1])]
    assert sorted(by_rosbags, key=lambda r: r[1]) == sorted(expected, key=lambda r: r[1])


@pytest.mark.pure
def test_repair_skips_a_damaged_chunk_and_keeps_the_rest_and_the_original(tmp_path, capsys):
    bag, f, rows, damaged = _damaged_bag(tmp_path, 4)
    with pytest.raises(BagError):
        read_bag_info(bag)
    assert cli.main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    kept = _kept(rows, 4)
    assert len(kept) == N_CHUNKS * PER_CHUNK - PER_CHUNK == 330
    _check_readers(bag, kept)
    # the damaged original is kept beside the repaired file, byte for byte
    assert (bag / (f.name + '.damaged')).read_bytes() == damaged
    # metadata.yaml matches what was kept
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 330
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == {'/a': 240 - 20, '/b': 120 - 10}
    assert meta['duration']['nanoseconds'] == (N_CHUNKS * PER_CHUNK - 1) * MS
    # what was dropped: chunk 4 = messages 120..149; /b 120, 123, .., 147; /a the others
    assert f'{bag}: repaired, 330 messages kept of 360 (30 dropped)' in out
    assert '/a: 20 messages, log time 1700000000.121-1700000000.149 s' in out
    assert '/b: 10 messages, log time 1700000000.120-1700000000.147 s' in out
    assert f'{f.name}.damaged' in out
    report = repair_bag(bag)                     # idempotent
    assert report.was_complete and report.messages_recovered == 330


@pytest.mark.pure
def test_repair_report_numbers(tmp_path):
    bag, _, _, _ = _damaged_bag(tmp_path, 7)
    report = repair_bag(bag)
    assert not report.was_complete
    assert report.messages_recovered == 330 and report.messages_dropped == 30
    assert report.topic_counts == {'/a': 220, '/b': 110}
    # chunk 7 = messages 210..239: /b 210..237 (10), /a 211..239 (20)
    assert report.dropped_by_topic() == {'/a': (20, T0 + 211 * MS, T0 + 239 * MS),
                                         '/b': (10, T0 + 210 * MS, T0 + 237 * MS)}


@pytest.mark.pure
def test_repair_with_out_leaves_the_input_untouched(tmp_path, capsys):
    bag, f, rows, damaged = _damaged_bag(tmp_path, 2)
    before = sorted(p.name for p in bag.iterdir())
    out = tmp_path / 'fixed'
    assert cli.main(['bag', 'repair', str(bag), '--out', str(out)]) == 0
    assert f.read_bytes() == damaged and sorted(p.name for p in bag.iterdir()) == before
    _check_readers(out, _kept(rows, 2))
    assert sorted(p.name for p in out.iterdir()) == ['bag_0.mcap', 'metadata.yaml']
    capsys.readouterr()
    # an existing non-empty --out is refused (exit 2, one line naming --out)
    assert cli.main(['bag', 'repair', str(bag), '--out', str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--overwrite' in err[0] and str(out) in err[0]
    assert cli.main(['bag', 'repair', str(bag), '--out', str(out), '--overwrite']) == 0
    _check_readers(out, _kept(rows, 2))
    capsys.readouterr()
    assert cli.main(['bag', 'repair', str(bag), '--out', str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and '--out' in err[0]
    assert f.read_bytes() == damaged


@pytest.mark.pure
def test_repair_resyncs_past_a_record_header_with_a_bad_length(tmp_path):
    bag = tmp_path / 'bag'
    rows = _write_bag(bag)
    (f,) = bag.glob('*.mcap')
    ci = _chunks(f)[5]
    data = bytearray(f.read_bytes())
    data[ci.chunk_start_offset + 1 + 6] = 0x7F     # length ~ 2**55: overruns the file
    f.write_bytes(bytes(data))
    report = repair_bag(bag)
    kept = _kept(rows, 5)
    assert report.messages_recovered == len(kept) == 330
    _check_readers(bag, kept)
    # chunk 5 = messages 150..179 (from the summary's chunk index and its message indexes)
    assert report.dropped_by_topic() == {'/a': (20, T0 + 151 * MS, T0 + 179 * MS),
                                         '/b': (10, T0 + 150 * MS, T0 + 177 * MS)}
    assert (bag / (f.name + '.damaged')).read_bytes() == bytes(data)


@pytest.mark.pure
def test_repair_of_a_cut_tail_keeps_every_whole_chunk(tmp_path, capsys):
    bag = tmp_path / 'bag'
    rows = _write_bag(bag)
    (f,) = bag.glob('*.mcap')
    chunks = _chunks(f)
    data = f.read_bytes()
    cut = int(len(data) * 0.6)
    whole = sum(1 for ci in chunks if ci.chunk_start_offset + ci.chunk_length <= cut)
    assert 0 < whole < N_CHUNKS
    f.write_bytes(data[:cut])
    (bag / 'metadata.yaml').unlink()             # a killed recorder writes none
    assert cli.main(['bag', 'repair', str(bag)]) == 0
    out = capsys.readouterr().out
    kept = rows[:whole * PER_CHUNK]
    _check_readers(bag, kept)
    assert f'{bag}: repaired, {len(kept)} messages kept' in out
    assert (bag / (f.name + '.damaged')).read_bytes() == data[:cut]


@pytest.mark.pure
def test_repair_of_a_split_bag_with_damage_in_the_second_file(tmp_path):
    bag = tmp_path / 'split'
    rows0 = _write_bag(bag, file_name='split_0.mcap', n_chunks=4)
    rows1 = _write_bag(bag, file_name='split_1.mcap', first=4 * PER_CHUNK, n_chunks=N_CHUNKS)
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']       # the second file's: list both
    info['relative_file_paths'] = ['split_0.mcap', 'split_1.mcap']
    info['files'] = [dict(info['files'][0], path='split_0.mcap', message_count=120),
                     dict(info['files'][0], path='split_1.mcap')]
    info['message_count'] = 120 + 360
    for t in info['topics_with_message_count']:
        t['message_count'] = {'/a': 80 + 240, '/b': 40 + 120}[t['topic_metadata']['name']]
    (bag / 'metadata.yaml').write_text(yaml.safe_dump(meta))
    first = (bag / 'split_0.mcap').read_bytes()
    _check_readers(bag, rows0 + rows1)
    _flip_in_chunk_data(bag / 'split_1.mcap', 3)
    report = repair_bag(bag)
    kept = rows0 + _kept(rows1, 3, first=4 * PER_CHUNK)
    assert report.messages_recovered == len(kept) == 450
    _check_readers(bag, kept)
    assert (bag / 'split_0.mcap').read_bytes() == first          # intact: untouched
    assert not (bag / 'split_0.mcap.damaged').exists()
    assert (bag / 'split_1.mcap.damaged').is_file()
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['relative_file_paths'] == ['split_0.mcap', 'split_1.mcap']
    assert info['message_count'] == 450
    assert [x['message_count'] for x in info['files']] == [120, 330]
    assert {t['topic_metadata']['name']: t['message_count']
            for t in info['topics_with_message_count']} == {'/a': 300, '/b': 150}
    # the second file's chunk 3 = messages 210..239
    assert report.dropped_by_topic() == {'/a': (20, T0 + 211 * MS, T0 + 239 * MS),
                                         '/b': (10, T0 + 210 * MS, T0 + 237 * MS)}


@pytest.mark.pure
def test_repair_of_an_intact_bag_changes_nothing(tmp_path, capsys):
    bag = tmp_path / 'bag'
    _write_bag(bag)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert cli.main(['bag', 'repair', str(bag)]) == 0
    assert 'nothing to repair' in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


@pytest.mark.pure
def test_repair_help_says_what_it_keeps_and_where_the_original_goes(capsys):
    with pytest.raises(SystemExit):
        cli.main(['bag', 'repair', '--help'])
    flat = ' '.join(capsys.readouterr().out.split())
    assert '.damaged' in flat and '--out' in flat and 'intact' in flat


@pytest.mark.pure
@pytest.mark.parametrize('command', ['bag info', 'analyze', 'reestimate'])
def test_commands_on_a_killed_bag_tell_how_to_repair_it(tmp_path, capsys, command):
    bag = tmp_path / 'killed'
    _write_bag(bag)
    (f,) = bag.glob('*.mcap')
    f.write_bytes(f.read_bytes()[:int(f.stat().st_size * 0.6)])
    (bag / 'metadata.yaml').unlink()
    argv = command.split() + [str(bag)]
    if command != 'bag info':
        argv += ['--out', str(tmp_path / 'out')]
    capsys.readouterr()
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].endswith(f'auv-servo bag repair {bag}'), err[0]


@pytest.mark.pure
def test_damaged_bag_error_names_the_repair_command_for_a_file_argument(tmp_path):
    bag, f, _, _ = _damaged_bag(tmp_path, 1)
    with pytest.raises(BagError) as err:
        read_bag_info(f)
    assert str(err.value).endswith(f'auv-servo bag repair {f}')
    shutil.rmtree(bag)
