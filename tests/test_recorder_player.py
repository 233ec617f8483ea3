"""BagRecorder / BagPlayer with real rclpy publishers, and the record/play CLIs."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable

# Isolation (own domain, localhost only): tests/conftest.py.
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)

import numpy as np
import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Range

from auv_msgs_util.player import BagPlayer
from process_helpers import play_bag_fast
from auv_msgs_util.recorder import BagRecorder
from auv_msgs_util.rosbag2_mcap import (Rosbag2Writer, iter_messages,
                                        qos_profile_to_yaml, read_bag_info, repair_bag)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
SRC = str(Path(__file__).resolve().parents[1] / 'src' / 'auv_msgs_util')
T0 = 1_700_000_000_000_000_000


@pytest.fixture()
def ros():
    """Own context + executor; yields (context, executor); everything torn down after."""
    ctx = Context()
    rclpy.init(context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    try:
        yield ctx, ex
    finally:
        ex.shutdown(timeout_sec=1.0)
        rclpy.shutdown(context=ctx)


def spin_until(ex: SingleThreadedExecutor, cond: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        ex.spin_once(timeout_sec=0.01)
    return cond()


def spin_for(ex: SingleThreadedExecutor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        ex.spin_once(timeout_sec=min(0.005, max(0.0, deadline - time.monotonic())))


def _range(i: int) -> Range:
    m = Range()
    m.range = 0.5 * i
    m.header.frame_id = 'sonar'
    m.header.stamp.sec = i
    return m


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env['PYTHONPATH'] = SRC + os.pathsep + env.get('PYTHONPATH', '')
    return env


def _run(module: str, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', module, *args], env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def _assert_one_line_error(proc: subprocess.CompletedProcess) -> None:
    assert proc.returncode != 0
    assert 'Traceback' not in proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert 'error' in lines[0]


# ---------------------------------------------------------------- in-process recording
@pytest.mark.graph
def test_records_every_published_message(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    node = rclpy.create_node('publisher_node', context=ctx)
    pub_r = node.create_publisher(Range, '/sonar/range', 10)
    pub_o = node.create_publisher(Odometry, '/odom', qos_profile_sensor_data)
    rec = BagRecorder(tmp_path / 'bag', ['/sonar/range', 'odom'], context=ctx)
    ex.add_node(node)
    ex.add_node(rec)
    assert spin_until(ex, lambda: pub_r.get_subscription_count() == 1
                      and pub_o.get_subscription_count() == 1, 10.0)
    n = 150
    for i in range(n):  # 100 Hz
        pub_r.publish(_range(i))
        o = Odometry()
        o.pose.pose.position.x = float(i)
        pub_o.publish(o)
        spin_for(ex, 0.01)
    assert spin_until(ex, lambda: rec.recorded_counts() == {'/sonar/range': n, '/odom': n},
                      10.0), rec.recorded_counts()
    ex.remove_node(rec)
    rec.close()
    node.destroy_node()
    info = read_bag_info(tmp_path / 'bag')
    assert info.topics['/sonar/range'].type_hash.startswith('RIHS01_')
    assert 'reliability: reliable' in info.topics['/sonar/range'].offered_qos_profiles
    assert 'reliability: best_effort' in info.topics['/odom'].offered_qos_profiles
    with Reader(tmp_path / 'bag') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        rows = [(c.topic, TYPESTORE.deserialize_cdr(raw, c.msgtype))
                for c, _, raw in reader.messages()]
    assert counts == {'/sonar/range': n, '/odom': n}
    assert [m.range for t, m in rows if t == '/sonar/range'] == [0.5 * i for i in range(n)]
    assert [m.pose.pose.position.x for t, m in rows if t == '/odom'] == [
        float(i) for i in range(n)]
    for m in iter_messages(tmp_path / 'bag'):
        assert 0 <= m.log_time_ns - m.publish_time_ns < 1_000_000_000  # source timestamp


@pytest.mark.graph
@pytest.mark.parametrize('depth', [None, 1000])
def test_a_burst_while_the_recorder_is_held_up_is_kept_up_to_its_queue_depth(
        ros, tmp_path: Path, depth: int | None) -> None:
    # 5,000 messages (0.16 s at 32,000 msg/s) published while the recorder's executor does not
    # spin, as when its thread is held up: the default depth keeps them all, depth 1000 only
    # the last 1000 (the loss the end-to-end benchmark saw at that depth)
    ctx, ex = ros
    node = rclpy.create_node('burst_publisher', context=ctx)
    pub = node.create_publisher(
        Range, '/burst', QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    kwargs = {} if depth is None else {'queue_depth': depth}
    rec = BagRecorder(tmp_path / 'bag', ['/burst'], context=ctx, **kwargs)
    ex.add_node(rec)
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    n = 5000
    for i in range(n):
        pub.publish(_range(i))
    expected = n if depth is None else depth
    # wait while the recording makes progress (a loaded machine delivers the burst slower; a
    # whole 5 s without a new message ends the wait)
    last = -1
    while (got := rec.recorded_counts().get('/burst', 0)) < expected and got != last:
        last = got
        spin_until(ex, lambda: rec.recorded_counts().get('/burst', 0) >= expected, 5.0)
    spin_for(ex, 0.2)   # anything past the depth would arrive here
    ex.remove_node(rec)
    rec.close()
    node.destroy_node()
    ranges = [deserialize_message(m.data, Range).range for m in iter_messages(tmp_path / 'bag')]
    assert len(ranges) == expected
    assert ranges == [0.5 * i for i in range(n - expected, n)]   # the newest, in order


@pytest.mark.graph
def test_a_bad_queue_depth_is_refused_before_the_bag_exists(ros, tmp_path: Path) -> None:
    from auv_msgs_util.errors import UserError
    ctx, _ = ros
    with pytest.raises(UserError, match=r'^queue_depth = 0 is not allowed: must be .*>= 1'):
        BagRecorder(tmp_path / 'bag', ['/x'], context=ctx, queue_depth=0)
    assert not (tmp_path / 'bag').exists()


@pytest.mark.graph
def test_all_topics_discovers_late_publishers(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    rec = BagRecorder(tmp_path / 'all', all_topics=True, context=ctx, discovery_period_s=0.1)
    node = rclpy.create_node('late_node', context=ctx)
    ex.add_node(rec)
    ex.add_node(node)
    spin_for(ex, 0.3)
    pub = node.create_publisher(Range, '/late/range', 10)
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    for i in range(20):
        pub.publish(_range(i))
        spin_for(ex, 0.005)
    assert spin_until(ex, lambda: rec.recorded_counts().get('/late/range') == 20, 5.0)
    ex.remove_node(rec)
    rec.close()
    node.destroy_node()
    assert read_bag_info(tmp_path / 'all').topics['/late/range'].message_count == 20


@pytest.mark.graph
def test_log_time_follows_sim_time(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    node = rclpy.create_node('sim_node', context=ctx)
    clock_pub = node.create_publisher(Clock, '/clock', 10)
    pub = node.create_publisher(Range, '/r', 10)
    rec = BagRecorder(tmp_path / 'sim', ['/r'], context=ctx,
                      parameter_overrides=[Parameter('use_sim_time', value=True)])
    ex.add_node(node)
    ex.add_node(rec)
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1
                      and clock_pub.get_subscription_count() >= 1, 10.0)
    for k in range(5):
        c = Clock()
        c.clock.sec = 100 + k
        clock_pub.publish(c)
        assert spin_until(ex, lambda: rec.get_clock().now().nanoseconds
                          == (100 + k) * 10**9, 5.0)
        pub.publish(_range(k))
        assert spin_until(ex, lambda: rec.recorded_counts().get('/r') == k + 1, 5.0)
    ex.remove_node(rec)
    rec.close()
    node.destroy_node()
    assert [m.log_time_ns for m in iter_messages(tmp_path / 'sim')] == [
        (100 + k) * 10**9 for k in range(5)]


# ---------------------------------------------------------------- play -> record
def _synthetic_bag(path: Path, n: int = 120, period_ns: int = 10_000_000) -> list[bytes]:
    datas = [bytes(serialize_message(_range(i))) for i in range(n)]
    with Rosbag2Writer(path) as w:
        w.add_topic('/sonar/range', 'sensor_msgs/msg/Range',
                    qos_profiles_yaml=qos_profile_to_yaml([QoSProfile(depth=10)]))
        for i, d in enumerate(datas):
            w.write('/sonar/range', d, T0 + i * period_ns, T0 + i * period_ns)
    return datas


@pytest.mark.graph
def test_play_then_record_keeps_count_order_and_spacing(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    datas = _synthetic_bag(tmp_path / 'in')
    rec = BagRecorder(tmp_path / 'out', ['/sonar/range'], context=ctx)
    player = BagPlayer(str(tmp_path / 'in'), context=ctx)
    ex.add_node(rec)
    pub = player.topic_publishers()['/sonar/range']
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1, 10.0)
    assert pub.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    th = threading.Thread(target=player.play)
    th.start()
    ok = spin_until(ex, lambda: rec.recorded_counts().get('/sonar/range') == len(datas), 15.0)
    th.join(10.0)
    ex.remove_node(rec)
    rec.close()
    player.destroy_node()
    assert ok, rec.recorded_counts()
    out = list(iter_messages(tmp_path / 'out'))
    assert [m.data for m in out] == datas
    spacing = np.diff([m.log_time_ns for m in out]) / 1e6  # [ms]
    assert abs(np.median(spacing) - 10.0) < 1.5
    total = (out[-1].log_time_ns - out[0].log_time_ns) / 1e6
    # the player schedules against the bag's clock, so lateness does not accumulate; allow a
    # loaded 2-core machine one late message (100 ms) at the end
    assert abs(total - 10.0 * (len(datas) - 1)) < 100.0


@pytest.mark.graph
def test_play_fast_delivers_everything(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    datas = _synthetic_bag(tmp_path / 'in', n=300)
    rec = BagRecorder(tmp_path / 'out', ['/sonar/range'], context=ctx)
    ex.add_node(rec)
    result: dict[str, int] = {}
    th = threading.Thread(target=lambda: result.setdefault('n', play_bag_fast(
        str(tmp_path / 'in'), context=ctx, wait_for_subscribers=1)))
    th.start()
    ok = spin_until(ex, lambda: rec.recorded_counts().get('/sonar/range') == len(datas), 15.0)
    th.join(10.0)
    ex.remove_node(rec)
    rec.close()
    assert ok and result['n'] == len(datas)
    assert [m.data for m in iter_messages(tmp_path / 'out')] == datas


@pytest.mark.graph
def test_player_publishes_bag_clock(ros, tmp_path: Path) -> None:
    ctx, ex = ros
    _synthetic_bag(tmp_path / 'in', n=30)
    node = rclpy.create_node('clock_listener', context=ctx)
    stamps: list[int] = []
    node.create_subscription(Clock, '/clock',
                             lambda m: stamps.append(m.clock.sec * 10**9 + m.clock.nanosec),
                             qos_profile_sensor_data)
    ex.add_node(node)
    player = BagPlayer(str(tmp_path / 'in'), context=ctx, clock=True)
    cpub = player._clock_pub
    assert spin_until(ex, lambda: cpub.get_subscription_count() == 1, 10.0)
    th = threading.Thread(target=player.play)
    th.start()
    while th.is_alive():
        ex.spin_once(timeout_sec=0.01)
    spin_for(ex, 0.2)
    player.destroy_node()
    node.destroy_node()
    # /clock is best effort, depth 1 (as rosbag2 plays it): a listener starved by a loaded
    # machine may miss some; what it gets is bag time, in order, up to the last message
    assert len(stamps) >= 10
    assert stamps == sorted(stamps)
    assert T0 <= stamps[0] and stamps[-1] == T0 + 29 * 10_000_000


# ---------------------------------------------------------------- CLI, signals, crashes
def _start_recorder(spawn, out: Path, *args: str) -> subprocess.Popen:
    return spawn([sys.executable, '-m', 'auv_msgs_util.recorder', '-o', out, *args],
                 env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _publish_to_subprocess(ros, proc: subprocess.Popen, seconds: float,
                           timeout_s: float = 20.0) -> tuple[int, float]:
    """Publish Range at 100 Hz for ``seconds`` once the recorder subscribed."""
    ctx, ex = ros
    node = rclpy.create_node('cli_publisher', context=ctx)
    pub = node.create_publisher(Range, '/sonar/range', 10)
    ex.add_node(node)
    assert spin_until(ex, lambda: pub.get_subscription_count() == 1 or proc.poll() is not None,
                      timeout_s)
    assert proc.poll() is None, proc.stderr.read() if proc.stderr else ''
    spin_for(ex, 0.3)  # let the match settle on both sides
    t_start = time.monotonic()
    i = 0
    while time.monotonic() - t_start < seconds:
        pub.publish(_range(i))
        i += 1
        spin_for(ex, 0.01)
    return i, time.monotonic()


@pytest.mark.process
def test_cli_sigterm_and_sigint_finish_bag_cleanly(ros, tmp_path: Path, spawn) -> None:
    for sig in (signal.SIGTERM, signal.SIGINT):
        out = tmp_path / f'cli_{sig.name}'
        proc = _start_recorder(spawn, out, '/sonar/range', '--ros-args', '-r', '__node:=cli_rec')
        n, _ = _publish_to_subprocess(ros, proc, 1.0)
        time.sleep(0.5)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 0, err
        assert 'Traceback' not in err
        assert f'[cli_rec]: bag complete: {n} messages on 1 topic in {out}' in err, err
        info = read_bag_info(out)
        assert info.complete and info.topics['/sonar/range'].message_count == n
        with Reader(out) as reader:
            assert reader.message_count == n


@pytest.mark.process
def test_sigkilled_recorder_leaves_repairable_prefix(ros, tmp_path: Path, spawn) -> None:
    out = tmp_path / 'killed'
    proc = _start_recorder(spawn, out, '/sonar/range', '--flush-period', '0.2')
    n, t_end = _publish_to_subprocess(ros, proc, 2.0)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=20)
    assert not (out / 'metadata.yaml').exists()
    report = repair_bag(out)
    assert not report.was_complete
    with Reader(out) as reader:
        vals = [TYPESTORE.deserialize_cdr(raw, c.msgtype).range
                for c, _, raw in reader.messages()]
    # Everything published more than a flush period before the kill is on disk, in order.
    assert n - 40 <= len(vals) <= n
    assert vals == [0.5 * i for i in range(len(vals))]


@pytest.mark.process
def test_cli_user_errors_are_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / 'file'
    blocker.write_text('x')
    proc = _run('auv_msgs_util.recorder', '-o', str(blocker / 'bag'), '/x')
    assert proc.returncode == 2
    _assert_one_line_error(proc)
    good = tmp_path / 'good'
    _synthetic_bag(good, n=20)
    data = (good / 'good_0.mcap').read_bytes()
    cases = {'truncated.mcap': data[: len(data) // 2],
             'flipped.mcap': data[:300] + bytes([data[300] ^ 0x10]) + data[301:],
             'random.mcap': bytes(np.random.default_rng(7).integers(0, 256, 4000,
                                                                    dtype=np.uint8)),
             'text.mcap': b'hello, not a bag\n'}
    for name, blob in cases.items():
        (tmp_path / name).write_bytes(blob)
        _assert_one_line_error(_run('auv_msgs_util.player', str(tmp_path / name)))
    _assert_one_line_error(_run('auv_msgs_util.player', str(tmp_path / 'missing')))
    for depth in ('0', '-5'):
        proc = _run('auv_msgs_util.recorder', '-o', str(tmp_path / 'qd'), '--queue-depth',
                    depth, '/x')
        assert proc.returncode == 2 and 'Traceback' not in proc.stderr, proc.stderr
        assert proc.stderr.splitlines()[-1] == (
            f'record: error: --queue-depth {depth} is not allowed: must be >= 1 (the '
            'keep-last depth of each subscription)')
        assert not (tmp_path / 'qd').exists()
    for module in ('auv_msgs_util.recorder', 'auv_msgs_util.player'):
        proc = _run(module, '--help')
        assert proc.returncode == 0 and 'usage' in proc.stdout


@pytest.mark.process
def test_cli_play_runs_to_completion(ros, tmp_path: Path) -> None:
    _synthetic_bag(tmp_path / 'in', n=20)
    proc = _run('auv_msgs_util.player', str(tmp_path / 'in'), '--rate', '4', '--clock',
                '--delay', '0', '--ros-args', '-r', '__node:=cli_player')
    assert proc.returncode == 0, proc.stderr
    assert 'Traceback' not in proc.stderr
