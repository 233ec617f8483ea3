"""``graph.RECORDER_DRAIN`` (on by default): on sim time the recorder is on no executor and the
lockstep loop drains its subscriptions at the end of each control tick. Its bag must hold what
the recorder on the graph's executor records (every message, the same bytes in the same order),
each message logged at the first /clock at or after its send time, the same in every run, and
a full disk must still stop the run with the bag's prefix kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from auv_msgs_util.recorder import import_message_type
from auv_plant_sim.graph import graph
from auv_plant_sim.scenario.model import load_scenario
from disk_helpers import fill_disk_at
from scenario_helpers import run_recorded

pytestmark = pytest.mark.graph

#: Topics whose messages carry the sim time they were made at in header.stamp (a command and
#: the controller state carry the stamp of the estimate they used, which is no later).
STAMPED = {'/sonar/range': 'sensor_msgs/msg/Range', '/truth/odom': 'nav_msgs/msg/Odometry',
           '/range_estimate': 'nav_msgs/msg/Odometry'}


def _stamp(m, topic: str) -> int:
    if topic == 'clock':
        msg = deserialize_message(m.data, import_message_type('rosgraph_msgs/msg/Clock'))
        stamp = msg.clock
    else:
        stamp = deserialize_message(m.data, import_message_type(STAMPED[topic])).header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _run(bag: Path, monkeypatch, drain: bool, duration_s: float = 6.0, **kw):
    monkeypatch.setattr(graph, 'RECORDER_DRAIN', drain)
    return run_recorded(bag, duration_s, **kw)


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_drained_recorder_records_what_the_executor_delivers(tmp_path, monkeypatch, executor):
    drained, a = _run(tmp_path / 'drain', monkeypatch, True, executor=executor)
    delivered, b = _run(tmp_path / 'executor', monkeypatch, False, executor=executor)
    assert np.array_equal(drained.x, delivered.x) and np.array_equal(drained.n, delivered.n)
    assert drained.metrics['recording']['complete']
    assert drained.metrics['recording']['messages_kept'] == sum(len(v) for v in a.values())
    assert set(a) == set(b) and len(a) >= 8
    for topic in ('/sonar/range', '/truth/odom', '/thruster/thrust', '/clock'):
        assert len(a[topic]) == drained.published[topic], topic   # the plant's own counts
    for topic in a:
        # /diagnostics only by count: its timer-driven counters and the CDR padding after its
        # strings (uninitialised in rclpy's serialization) differ from run to run
        if topic != '/diagnostics':
            assert [m.data for m in a[topic]] == [m.data for m in b[topic]], topic
    # log time: the first /clock at or after the send time (the header stamp: the sim time the
    # message was made at), so never before it and less than one control period after it
    period_ns = int(round(1e9 / load_scenario('sonar_spikes').control_rate_hz))
    clocks = {_stamp(m, 'clock') for m in a['/clock']}
    assert [m.log_time_ns for m in a['/clock']] == [_stamp(m, 'clock') for m in a['/clock']]
    for topic in STAMPED:
        for m in a[topic]:
            lag = m.log_time_ns - _stamp(m, topic)
            assert 0 <= lag < period_ns and m.log_time_ns in clocks, (topic, lag)
    # the publish time is the sender's (DDS source timestamp, wall clock), not the log time
    assert all(m.publish_time_ns != m.log_time_ns for m in a['/sonar/range'][1:])
    # and a second run logs every message at the same time
    _, again = _run(tmp_path / 'again', monkeypatch, True, executor=executor)
    for topic in a:
        assert [m.log_time_ns for m in a[topic]] == [m.log_time_ns for m in again[topic]], topic


def test_drained_recorder_stops_the_run_on_a_full_disk(tmp_path, monkeypatch):
    # ENOSPC while draining: the run stops early and says why, the bag keeps a readable
    # prefix, as with the recorder on the executor (tests/test_recording_safety.py)
    fill_disk_at(monkeypatch, 60_000)
    result, by_topic = _run(tmp_path / 'full', monkeypatch, True, duration_s=60.0)
    m = result.metrics
    assert m['stopped_early'] and m['stop_reason'] == 'recording failed', m['stop_reason']
    assert not m['recording']['complete'] and 'disk full' in m['recording']['error']
    assert m['duration_s'] < 59.0
    kept = sum(len(v) for v in by_topic.values())
    assert 0 < kept == m['recording']['messages_kept'], (kept, m['recording'])
