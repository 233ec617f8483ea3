"""Fuzzing the bag tools with damaged input (issue 5).

A small valid bag (5 s of the paper step through the node graph) is made once; from it come
truncated copies (many offsets), bit-flipped copies (many positions), random bytes, a
zero-length file, a folder without an .mcap and a valid bag with garbage ``metadata.yaml``.
Each goes to ``auv-servo bag info``, ``analyze``, ``reestimate`` and ``bag repair`` (in process
through ``auv_plant_sim.cli.main``; a few through the real ``.venv/bin/auv-servo``) and to
``play`` (``python -m auv_msgs_util.player BAG --rate 0``, a subprocess). Every call must either
succeed (``bag repair`` may recover the intact part of a truncated or bit-flipped file, and the
repaired bag must then read cleanly) or fail with one clear line on stderr and a non-zero exit:
never a traceback, never a hang (subprocesses have timeouts).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.context import Context

from auv_plant_sim import cli
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.run import run_scenario

BIN = Path(sys.executable).parent
MAGIC = b'\x89MCAP0\r\n'
FUZZ = settings(derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.fixture(scope='module')
def valid_bag(tmp_path_factory) -> Path:
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        bag = tmp_path_factory.mktemp('valid') / 'bag'
        run_scenario(load_scenario('paper_step').replace(duration_s=5.0), context=ctx,
                     record_dir=bag)
    finally:
        rclpy.try_shutdown(context=ctx)
    assert (bag / 'metadata.yaml').is_file() and len(list(bag.glob('*.mcap'))) == 1
    return bag


def mcap_of(bag: Path) -> Path:
    (f,) = bag.glob('*.mcap')
    return f


class Workdir:
    """Unique folders under one tmp dir (hypothesis examples share the function's tmp_path)."""

    def __init__(self, root: Path) -> None:
        self.root, self.n = root, 0

    def new(self, name: str) -> Path:
        self.n += 1
        path = self.root / f'{self.n:04d}_{name}'
        path.mkdir()
        return path


@pytest.fixture
def work(tmp_path) -> Workdir:
    return Workdir(tmp_path)


def variant(valid: Path, dest: Path, data: bytes, *, metadata: bytes | None = None) -> Path:
    """A copy of the valid bag folder with the .mcap replaced by ``data``."""
    bag = dest / 'bag'
    shutil.copytree(valid, bag)
    mcap_of(bag).write_bytes(data)
    if metadata is not None:
        (bag / 'metadata.yaml').write_bytes(metadata)
    return bag


def run_cli(capsys, args: list) -> tuple[int, str, str]:
    """``auv-servo ARGS`` in process; an exception escaping main() is a bug."""
    capsys.readouterr()
    argv = [str(a) for a in args]
    try:
        rc = cli.main(argv)
    except SystemExit as exc:            # argparse
        rc = exc.code if isinstance(exc.code, int) else 2
    except BaseException as exc:
        pytest.fail(f'auv-servo {" ".join(argv)}: uncaught {type(exc).__name__}: {exc}')
    out, err = capsys.readouterr()
    return rc, out, err


def assert_ok_or_one_line_error(what: str, rc: int, out: str, err: str,
                                prefix: str = 'auv-servo: error: ') -> bool:
    """True on success; otherwise assert one clear error line and a non-zero exit."""
    assert 'Traceback' not in out + err, f'{what}: traceback\n{err[-2000:]}'
    if rc == 0:
        return True
    lines = [line for line in err.splitlines() if line.strip()]
    assert lines, f'{what}: exit {rc} without a message'
    assert len(lines) == 1, f'{what}: more than one line on stderr:\n{err[-2000:]}'
    assert lines[0].startswith(prefix) and len(lines[0]) > len(prefix) + 5, \
        f'{what}: unclear error {lines[0]!r}'
    return False


def check_all_tools(capsys, work: Workdir, bag: Path, label: str, *,
                    readable: bool | None = False) -> None:
    """info, analyze, reestimate, then repair (which changes the bag in place).

    ``readable``: False = the strict readers must refuse it, True = they must accept it,
    None = either (e.g. a bit flip that no checksum covers).
    """
    out = work.new('out')
    for args in (['bag', 'info', bag], ['analyze', bag, '--out', out / 'analysis'],
                 ['reestimate', bag, '--out', out / 'reestimated']):
        rc, o, e = run_cli(capsys, args)
        ok = assert_ok_or_one_line_error(f'{label}: auv-servo {args[0]} {args[1]}', rc, o, e)
        if readable is not None:
            assert ok == readable, f'{label}: auv-servo {args[0]} {args[1]} exit {rc}: {e}'
    rc, o, e = run_cli(capsys, ['bag', 'repair', bag])
    if assert_ok_or_one_line_error(f'{label}: bag repair', rc, o, e):
        # a repair that claims success leaves a bag every strict reader accepts
        rc, o, e = run_cli(capsys, ['bag', 'info', bag])
        assert rc == 0, f'{label}: bag info after a successful repair: {e}'


# -- the valid bag itself ---------------------------------------------------------------------
@pytest.mark.graph
def test_valid_bag_passes_every_tool(capsys, work, valid_bag):
    bag = work.new('valid') / 'bag'
    shutil.copytree(valid_bag, bag)
    check_all_tools(capsys, work, bag, 'valid bag', readable=True)


# -- truncation -------------------------------------------------------------------------------
def _truncation_offsets(size: int) -> list[int]:
    return sorted({0, 1, 4, 7, 8, 9, 12, 17, 30, 64, 100, 200, 500, 1000, size // 4,
                   size // 2, 3 * size // 4, size - 200, size - 100, size - 40, size - 30,
                   size - 20, size - 9, size - 8, size - 1})


@pytest.mark.graph
def test_truncated_at_chosen_offsets(capsys, work, valid_bag):
    data = mcap_of(valid_bag).read_bytes()
    for cut in _truncation_offsets(len(data)):
        bag = variant(valid_bag, work.new(f'cut{cut}'), data[:cut])
        check_all_tools(capsys, work, bag, f'truncated at {cut} of {len(data)}')


@pytest.mark.evidence
@pytest.mark.graph
@settings(FUZZ, max_examples=40)
@given(fraction=st.floats(0.0, 1.0, exclude_max=True))
def test_truncated_anywhere(capsys, work, valid_bag, fraction):
    data = mcap_of(valid_bag).read_bytes()
    cut = int(fraction * len(data))
    bag = variant(valid_bag, work.new('cut'), data[:cut])
    check_all_tools(capsys, work, bag, f'truncated at {cut} of {len(data)}')


# -- bit flips --------------------------------------------------------------------------------
@pytest.mark.evidence
@pytest.mark.graph
@settings(FUZZ, max_examples=60)
@given(fraction=st.floats(0.0, 1.0, exclude_max=True), bit=st.integers(0, 7))
def test_bit_flipped_anywhere(capsys, work, valid_bag, fraction, bit):
    data = bytearray(mcap_of(valid_bag).read_bytes())
    pos = int(fraction * len(data))
    data[pos] ^= 1 << bit
    bag = variant(valid_bag, work.new('flip'), bytes(data))
    # a flip no checksum covers (e.g. inside a record's padding) may still read: either way
    check_all_tools(capsys, work, bag, f'bit {bit} flipped at byte {pos} of {len(data)}',
                    readable=None)


@pytest.mark.graph
def test_bit_flips_in_header_footer_and_summary(capsys, work, valid_bag):
    data = mcap_of(valid_bag).read_bytes()
    n = len(data)
    for pos in sorted({0, 3, 7, 8, 9, 13, 20, 40, n // 3, n - 300, n - 120, n - 60, n - 37,
                       n - 30, n - 20, n - 12, n - 9, n - 4, n - 1}):
        flipped = bytearray(data)
        flipped[pos] ^= 0x10
        bag = variant(valid_bag, work.new(f'flip{pos}'), bytes(flipped))
        check_all_tools(capsys, work, bag, f'byte {pos} of {n} xor 0x10', readable=None)


# -- random bytes, empty file, no mcap, garbage metadata ------------------------------------
@pytest.mark.evidence
@pytest.mark.graph
@settings(FUZZ, max_examples=40)
@given(payload=st.binary(max_size=2048), with_magic=st.booleans())
def test_random_bytes(capsys, work, valid_bag, payload, with_magic):
    data = (MAGIC + payload) if with_magic else payload
    bag = variant(valid_bag, work.new('random'), data)
    check_all_tools(capsys, work, bag, f'{len(data)} random bytes (magic {with_magic})')
    single = work.new('file') / 'random.mcap'
    single.write_bytes(data)
    check_all_tools(capsys, work, single, f'{len(data)} random bytes as a .mcap file')


@pytest.mark.graph
def test_zero_length_file_and_folder(capsys, work, valid_bag):
    bag = variant(valid_bag, work.new('empty'), b'')
    check_all_tools(capsys, work, bag, 'zero-length .mcap in a bag folder')
    single = work.new('file') / 'empty.mcap'
    single.write_bytes(b'')
    check_all_tools(capsys, work, single, 'zero-length .mcap file')


@pytest.mark.graph
def test_folder_without_mcap(capsys, work, valid_bag):
    empty = work.new('nomcap')
    check_all_tools(capsys, work, empty, 'empty folder')
    only_meta = work.new('onlymeta')
    shutil.copy(valid_bag / 'metadata.yaml', only_meta / 'metadata.yaml')
    check_all_tools(capsys, work, only_meta, 'folder with metadata.yaml but no .mcap')
    other = work.new('other')
    (other / 'notes.txt').write_text('not a bag\n')
    check_all_tools(capsys, work, other, 'folder with other files')
    check_all_tools(capsys, work, work.root / 'does-not-exist', 'missing path')


GARBAGE_METADATA = [
    b'', b'\x00\xff\xfe garbage \x80', b'null\n', b'[]\n', b'42\n', b'{{{{ not: yaml',
    b'rosbag2_bagfile_information: 5\n',
    b'rosbag2_bagfile_information: {}\n',
    b'rosbag2_bagfile_information: {relative_file_paths: 5, storage_identifier: mcap}\n',
    b'rosbag2_bagfile_information: {relative_file_paths: [bag_0.mcap], '
    b'storage_identifier: sqlite3}\n',
    b'rosbag2_bagfile_information: {relative_file_paths: [missing.mcap], '
    b'storage_identifier: mcap}\n',
    b'rosbag2_bagfile_information: {relative_file_paths: [[1, 2]], storage_identifier: mcap}\n',
    b'rosbag2_bagfile_information: {relative_file_paths: [".."], storage_identifier: mcap}\n',
    b'rosbag2_bagfile_information:\n  relative_file_paths: bag_0.mcap\n'
    b'  storage_identifier: mcap\n',
    b'rosbag2_bagfile_information:\n  version: [9]\n  relative_file_paths: [bag_0.mcap]\n'
    b'  storage_identifier: mcap\n  message_count: many\n  topics_with_message_count: 7\n',
    b'!!python/object/apply:os.system ["echo pwned"]\n',
    b'a: &a [*a]\n',
]


@pytest.mark.graph
def test_valid_bag_with_garbage_metadata(capsys, work, valid_bag):
    data = mcap_of(valid_bag).read_bytes()
    for i, meta in enumerate(GARBAGE_METADATA):
        bag = variant(valid_bag, work.new(f'meta{i}'), data, metadata=meta)
        # the .mcap itself is intact: refusing the folder or reading it past the metadata
        # are both fine, a traceback is not
        check_all_tools(capsys, work, bag, f'metadata.yaml = {meta[:60]!r}', readable=None)


@pytest.mark.graph
@settings(FUZZ, max_examples=15)
@given(meta=st.binary(max_size=300) | st.text(max_size=300).map(str.encode))
def test_valid_bag_with_random_metadata(capsys, work, valid_bag, meta):
    bag = variant(valid_bag, work.new('meta'), mcap_of(valid_bag).read_bytes(), metadata=meta)
    check_all_tools(capsys, work, bag, f'metadata.yaml = {meta[:60]!r}', readable=None)


# -- through the real executables -------------------------------------------------------------
def _proc(cmd: list, timeout: float = 60.0) -> tuple[int, str, str]:
    try:
        p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True,
                           timeout=timeout, env=dict(os.environ), stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pytest.fail(f'{" ".join(map(str, cmd))}: hung for {timeout} s')
    return p.returncode, p.stdout, p.stderr


def _damaged(valid_bag: Path, work: Workdir) -> dict[str, Path]:
    data = mcap_of(valid_bag).read_bytes()
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0x01
    nomcap = work.new('nomcap')
    return {
        'truncated': variant(valid_bag, work.new('cut'), data[:len(data) // 2]),
        'bit-flipped': variant(valid_bag, work.new('flip'), bytes(flipped)),
        'zero-length': variant(valid_bag, work.new('empty'), b''),
        'random bytes': variant(valid_bag, work.new('random'), MAGIC + os.urandom(0) +
                                bytes(range(256)) * 4),
        'no mcap': nomcap,
        'garbage metadata': variant(valid_bag, work.new('meta'), data,
                                    metadata=b'rosbag2_bagfile_information: 5\n'),
    }


@pytest.mark.process
def test_auv_servo_executable_on_damaged_bags(work, valid_bag):
    exe = BIN / 'auv-servo'
    bags = _damaged(valid_bag, work)
    for label in ('truncated', 'bit-flipped', 'zero-length'):
        for args in (['bag', 'info', bags[label]],
                     ['analyze', bags[label], '--out', work.new('an')]):
            rc, out, err = _proc([exe, *args])
            assert rc != 0, f'{label}: {args[:2]} succeeded on a damaged bag'
            assert_ok_or_one_line_error(f'{label}: auv-servo {args[0]}', rc, out, err)
    rc, out, err = _proc([exe, 'bag', 'repair', bags['truncated']])
    assert rc == 0, f'repair of a truncated bag failed: {err}'
    rc, out, err = _proc([exe, 'bag', 'info', bags['truncated']])
    assert rc == 0 and 'complete:  yes' in out, err


@pytest.mark.process
def test_play_on_damaged_and_valid_bags(work, valid_bag):
    def play(bag: Path) -> tuple[int, str, str]:
        return _proc([sys.executable, '-m', 'auv_msgs_util.player', bag, '--rate', '0',
                      '--delay', '0'], timeout=60.0)

    for label, bag in _damaged(valid_bag, work).items():
        rc, out, err = play(bag)
        assert rc != 0, f'play {label}: exit 0 on a damaged bag'
        assert_ok_or_one_line_error(f'play {label}', rc, out, err, prefix='play: error: ')
    single = work.new('file') / 'empty.mcap'
    single.write_bytes(b'')
    rc, out, err = play(single)
    assert rc != 0
    assert_ok_or_one_line_error('play empty .mcap', rc, out, err, prefix='play: error: ')
    rc, out, err = play(valid_bag)
    assert rc == 0 and 'Traceback' not in err, err[-2000:]
