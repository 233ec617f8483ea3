"""No recording lost or misreported: overwrite refusal, SIGTERM, disk full, bounded flush loss."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from mcap_ros2.reader import read_ros2_messages
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from auv_msgs_util.rosbag2_mcap import (RESERVE_NAME, BagError, Rosbag2Writer, iter_messages,
                                        prepare_bag_dir, read_bag_info)
from auv_msgs_util.stop_signals import StopSignals
from auv_plant_sim import cli
from disk_helpers import fill_disk_at, full_disk_writer

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
BIN = Path(sys.executable).parent
T0 = 1_700_000_000_000_000_000
SONAR_PERIOD_NS = 50_000_000   # 20 Hz sonar of the shipped scenarios


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return env


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.startswith('auv-servo: error')]


def _sonar_stamps_ns(bag: Path) -> list[int]:
    """Header stamps of /sonar/range decoded by rosbags (an independent reader)."""
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == '/sonar/range']
        out = []
        for c, _t, raw in reader.messages(connections=conns):
            st = TYPESTORE.deserialize_cdr(raw, c.msgtype).header.stamp
            out.append(st.sec * 10**9 + st.nanosec)
    return out


def _assert_complete_prefix(bag: Path, kept: int, sim_time: bool = True) -> list[int]:
    """The bag is complete, every reader sees ``kept`` messages, sonar has no gap (on sim
    time: stamps exactly one sonar period apart; on the wall clock: increasing)."""
    info = read_bag_info(bag)
    assert info.complete
    assert sum(t.message_count for t in info.topics.values()) == kept
    assert sum(1 for _ in iter_messages(bag)) == kept
    with Reader(bag) as reader:
        assert reader.message_count == kept
    decoded = list(read_ros2_messages(str(bag / 'bag_0.mcap')))
    assert len(decoded) == kept
    stamps = _sonar_stamps_ns(bag)
    assert stamps, 'no sonar return kept'
    # every sonar return from the first to the last kept one: none missing inside the prefix
    gaps = [b - a for a, b in zip(stamps, stamps[1:])]
    if sim_time:
        assert gaps == [SONAR_PERIOD_NS] * (len(stamps) - 1)
    else:
        assert all(g > 0 for g in gaps)
    assert not (bag / RESERVE_NAME).exists()
    return stamps


# ---------------------------------------------------------------- overwrite refusal
@pytest.mark.graph
def test_run_refuses_to_replace_a_recording_unless_overwrite(tmp_path, capfd) -> None:
    out = tmp_path / 'R'
    assert cli.main(['run', '--duration', '2', '--out', str(out)]) == 0
    first = (out / 'bag' / 'bag_0.mcap').read_bytes()
    first_duration = read_bag_info(out / 'bag').duration_ns
    capfd.readouterr()
    assert cli.main(['run', '--duration', '1', '--out', str(out)]) == 2
    err = capfd.readouterr().err
    assert len(_error_lines(err)) == 1 and '--overwrite' in err and 'Traceback' not in err
    assert (out / 'bag' / 'bag_0.mcap').read_bytes() == first
    assert cli.main(['run', '--duration', '1', '--out', str(out), '--overwrite']) == 0
    assert read_bag_info(out / 'bag').duration_ns < first_duration
    # reestimate: same check, same option
    target = tmp_path / 'B2'
    assert cli.main(['reestimate', str(out / 'bag'), '--out', str(target)]) == 0
    before = (target / 'B2_0.mcap').read_bytes()
    capfd.readouterr()
    assert cli.main(['reestimate', str(out / 'bag'), '--out', str(target),
                     '--set', 'process_noise=0.001']) == 2
    assert len(_error_lines(capfd.readouterr().err)) == 1
    assert (target / 'B2_0.mcap').read_bytes() == before
    assert cli.main(['reestimate', str(out / 'bag'), '--out', str(target),
                     '--set', 'process_noise=0.001', '--overwrite']) == 0
    assert (target / 'B2_0.mcap').read_bytes() != before


@pytest.mark.pure
def test_overwrite_never_deletes_what_is_not_a_bag(tmp_path) -> None:
    d = tmp_path / 'notabag'
    d.mkdir()
    (d / 'thesis.tex').write_text('precious')
    with pytest.raises(BagError, match='not a bag folder'):
        prepare_bag_dir(d, overwrite=True)
    with pytest.raises(BagError, match='not a bag folder'):
        Rosbag2Writer(d, overwrite=True)
    assert (d / 'thesis.tex').read_text() == 'precious'
    (tmp_path / 'file').write_text('x')
    with pytest.raises(BagError, match='not a directory'):
        prepare_bag_dir(tmp_path / 'file', overwrite=True)


@pytest.mark.process
def test_record_cli_refuses_existing_bag_and_overwrites_on_request(tmp_path) -> None:
    bag = tmp_path / 'rec'
    with Rosbag2Writer(bag) as w:
        w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
        w.write('/x', b'\0\1\0\0\1\0\0\0\0\0\0\0', T0)
    before = (bag / 'rec_0.mcap').read_bytes()
    base = [sys.executable, '-m', 'auv_msgs_util.recorder', '-o', str(bag), '/x',
            '--max-duration', '0.5']
    proc = subprocess.run(base, env=_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and 'already exists' in proc.stderr
    assert (bag / 'rec_0.mcap').read_bytes() == before
    proc = subprocess.run(base + ['--overwrite'], env=_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert read_bag_info(bag).complete and (bag / 'rec_0.mcap').read_bytes() != before


# ---------------------------------------------------------------- signals
@pytest.mark.pure
def test_stop_signals_turn_sigterm_into_a_flag_and_restore_handlers() -> None:
    before = signal.getsignal(signal.SIGTERM)
    with StopSignals() as stop:
        assert not stop.requested and stop.exit_status() == 0
        os.kill(os.getpid(), signal.SIGTERM)
        deadline = time.monotonic() + 5
        while not stop.requested and time.monotonic() < deadline:
            time.sleep(0.01)
        assert stop.requested and stop() and stop.name == 'SIGTERM'
        assert stop.exit_status() == 143
    assert signal.getsignal(signal.SIGTERM) is before


@pytest.mark.process
def test_sigterm_to_run_finalises_bag_and_metrics(tmp_path, spawn) -> None:
    out = tmp_path / 'R'
    mcap = out / 'bag' / 'bag_0.mcap'
    proc = spawn([BIN / 'auv-servo', 'run', '--realtime', '--duration', '30', '--out', out],
                 env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    # wait for the run to be well under way: some flushed chunks on disk
    while not (mcap.exists() and mcap.stat().st_size > 20_000):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, 'run did not start recording'
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert 'Traceback' not in err and 'stopped early by SIGTERM' in err
    metrics = json.loads((out / 'metrics.json').read_text())
    assert metrics['stopped_early'] and metrics['stop_reason'] == 'SIGTERM'
    assert 0 < metrics['duration_s'] < 30
    rec = metrics['recording']
    assert rec['complete'] and rec['messages_kept'] == rec['messages_received'] > 0
    stamps = _assert_complete_prefix(out / 'bag', rec['messages_kept'], sim_time=False)
    # every sonar return the estimator saw up to the stop is in the bag (one may be in flight)
    assert abs(len(stamps) - metrics['estimator_counts']['returns']) <= 1


@pytest.mark.process
def test_sigterm_to_play_ends_it_cleanly(tmp_path, spawn) -> None:
    bag = tmp_path / 'in'
    with Rosbag2Writer(bag) as w:
        w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
        for i in range(50):
            w.write('/x', b'\0\1\0\0\1\0\0\0\0\0\0\0', T0 + i * 10_000_000)
    proc = spawn([sys.executable, '-m', 'auv_msgs_util.player', bag, '--loop', '--delay', '0'],
                 env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)
    assert proc.poll() is None, 'a looping player must still run'
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 0 and 'Traceback' not in err
    missing = subprocess.run([sys.executable, '-m', 'auv_msgs_util.player',
                              str(tmp_path / 'nope')], env=_env(), capture_output=True,
                             text=True, timeout=60)
    assert missing.returncode == 2 and missing.stderr.startswith('play: error: ')


@pytest.mark.graph
def test_reestimate_stopped_early_leaves_a_complete_prefix(tmp_path) -> None:
    from auv_plant_sim.analysis.reestimate import load_params, reestimate
    src = tmp_path / 'R'
    assert cli.main(['run', '--duration', '3', '--out', str(src)]) == 0
    calls = {'n': 0}

    def after_100() -> bool:
        calls['n'] += 1
        return calls['n'] > 100

    r = reestimate(str(src / 'bag'), str(tmp_path / 'B2'), load_params(),
                   should_stop=after_100)
    assert r['stopped_early'] and r['recording']['complete']
    full = read_bag_info(src / 'bag')
    got = read_bag_info(tmp_path / 'B2')
    copied = sum(got.topics[t].message_count for t in ('/sonar/range', '/truth/odom'))
    assert got.complete and copied == 100
    assert copied < sum(full.topics[t].message_count for t in ('/sonar/range', '/truth/odom'))


# ---------------------------------------------------------------- flush bound
def _fill_until_full(path: Path, limit: int, **kw) -> tuple[Rosbag2Writer, list[int], str]:
    w = full_disk_writer(limit)(path, flush_period_s=1e9, compression='none', **kw)
    w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
    times = []
    with pytest.raises(BagError, match='disk full') as ei:
        for i in range(1_000_000):
            t = T0 + i * 10_000_000    # 100 Hz of message time, arriving at once
            w.write('/x', bytes([0, 1, 0, 0]) + i.to_bytes(4, 'little') + bytes(92), t)
            times.append(t)
    w.close()
    return w, times, str(ei.value)


@pytest.mark.pure
@pytest.mark.parametrize('log_period_s', [0.25, 1.0])
def test_loss_on_a_full_disk_is_bounded_in_message_time(tmp_path, log_period_s) -> None:
    w, times, msg = _fill_until_full(tmp_path / 'b', 60_000, flush_log_period_s=log_period_s,
                                     flush_bytes=None)
    kept = [m.log_time_ns for m in iter_messages(tmp_path / 'b')]
    assert read_bag_info(tmp_path / 'b').complete
    assert kept == times[:len(kept)] and len(kept) > 0
    failed_at = T0 + len(times) * 10_000_000      # the message that did not fit
    assert failed_at - kept[-1] <= log_period_s * 1e9 + 10_000_000
    assert f'keeps {len(kept)} of the {len(times) + 1} messages' in msg


@pytest.mark.pure
def test_loss_on_a_full_disk_is_bounded_in_bytes(tmp_path) -> None:
    w, times, msg = _fill_until_full(tmp_path / 'b', 60_000, flush_log_period_s=None,
                                     flush_bytes=4096)
    kept = list(iter_messages(tmp_path / 'b'))
    assert len(kept) > 0 and read_bag_info(tmp_path / 'b').complete
    lost = len(times) + 1 - len(kept)
    assert lost * 100 <= 4096 + 100


# ---------------------------------------------------------------- disk full
def _try_mount_tmpfs(where: Path, size: str) -> bool:
    if os.geteuid() != 0 or shutil.which('mount') is None:
        return False
    proc = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={size}', 'tmpfs', str(where)],
                          capture_output=True, text=True)
    return proc.returncode == 0


def _check_disk_full_run(out: Path, rc: int, stderr: str) -> None:
    assert rc == 1, stderr
    assert 'Traceback' not in stderr
    (line,) = _error_lines(stderr)
    assert 'recording incomplete' in line and 'disk full (ENOSPC)' in line
    m = re.search(r'run stopped at t = ([\d.]+) s.*keeps (\d+) of the (\d+) messages', line)
    assert m, line
    stopped_s, kept, received = float(m[1]), int(m[2]), int(m[3])
    assert 0 < kept < received
    metrics = json.loads((out / 'metrics.json').read_text())
    rec = metrics['recording']
    assert not rec['complete'] and rec['messages_kept'] == kept
    assert rec['messages_received'] == received
    assert metrics['stopped_early'] and metrics['stop_reason'] == 'recording failed'
    assert metrics['duration_s'] == pytest.approx(stopped_s, abs=1e-3)
    stamps = _assert_complete_prefix(out / 'bag', kept)
    assert stamps[0] == 0
    # loss bounded in simulated time by the 1 s flush bound (+ one sonar period)
    assert stopped_s - stamps[-1] * 1e-9 <= 1.0 + SONAR_PERIOD_NS * 1e-9 + 1e-6


@pytest.mark.process
def test_disk_full_run_exits_nonzero_and_keeps_a_readable_prefix(tmp_path, capfd,
                                                                 monkeypatch) -> None:
    mnt = Path(tempfile.mkdtemp(prefix='auv_full_'))
    mounted = _try_mount_tmpfs(mnt, '150k')
    try:
        if mounted:       # a real small filesystem
            out = mnt / 'R'
            proc = subprocess.run([str(BIN / 'auv-servo'), 'run', '--out', str(out)],
                                  env=_env(), capture_output=True, text=True, timeout=300)
            saved = tmp_path / 'R'
            shutil.copytree(out, saved)    # copy out before unmounting
            _check_disk_full_run(saved, proc.returncode, proc.stderr)
            # the disk is now too full to even start a bag: one line, exit 1, no traceback
            again = subprocess.run([str(BIN / 'auv-servo'), 'run', '--out', str(mnt / 'R2')],
                                   env=_env(), capture_output=True, text=True, timeout=300)
            assert again.returncode == 1 and 'Traceback' not in again.stderr
            (line,) = _error_lines(again.stderr)
            assert 'cannot record' in line and 'No space left on device' in line
        else:             # no mount possible: the same with ENOSPC injected in the writer
            fill_disk_at(monkeypatch, 100_000)
            out = tmp_path / 'R'
            rc = cli.main(['run', '--out', str(out)])
            _check_disk_full_run(out, rc, capfd.readouterr().err)
    finally:
        if mounted:
            subprocess.run(['umount', str(mnt)], check=False)
        shutil.rmtree(mnt, ignore_errors=True)


@pytest.mark.pure
def test_space_reserve_lives_only_while_recording(tmp_path) -> None:
    w = Rosbag2Writer(tmp_path / 'b', flush_log_period_s=0.05)
    assert (tmp_path / 'b' / RESERVE_NAME).stat().st_size > 0
    w.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
    for i in range(20):
        w.write('/x', b'\0\1\0\0\1\0\0\0\0\0\0\0', T0 + i * 10_000_000)
    w.close()
    assert sorted(p.name for p in (tmp_path / 'b').iterdir()) == ['b_0.mcap', 'metadata.yaml']
    # a killed writer leaves it; bag repair removes it with the rest of the repair
    from auv_msgs_util.rosbag2_mcap import repair_bag
    k = Rosbag2Writer(tmp_path / 'k', flush_log_period_s=0.05)
    k.add_topic('/x', 'std_msgs/msg/String', schema_text='string data')
    for i in range(20):
        k.write('/x', b'\0\1\0\0\1\0\0\0\0\0\0\0', T0 + i * 10_000_000)
    k._file.close()                  # as if SIGKILLed: no summary, reserve left behind
    assert (tmp_path / 'k' / RESERVE_NAME).exists()
    report = repair_bag(tmp_path / 'k')
    assert not report.was_complete and report.messages_recovered >= 15
    assert not (tmp_path / 'k' / RESERVE_NAME).exists() and read_bag_info(tmp_path / 'k').complete
