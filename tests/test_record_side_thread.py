"""``graph.SIDE_NODES_THREAD`` (off by default) spins the recorder and the Foxglove bridge
on an executor of their own in a thread: the bag of a run without a fault must hold exactly
what the graph published, in order, as the recorder on the graph's executor records it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from auv_plant_sim.graph import graph
from auv_sonar_servo.estimator_pipeline import ScreeningParams
from scenario_helpers import run_recorded

pytestmark = pytest.mark.graph


def _run(tmp_path: Path, monkeypatch, thread: bool):
    monkeypatch.setattr(graph, 'SIDE_NODES_THREAD', thread)
    return run_recorded(tmp_path / ('thread' if thread else 'same'))


def test_threaded_recorder_keeps_every_message_in_order(tmp_path, monkeypatch):
    threaded, a = _run(tmp_path, monkeypatch, True)
    same, b = _run(tmp_path, monkeypatch, False)
    assert np.array_equal(threaded.x, same.x) and np.array_equal(threaded.n, same.n)
    assert threaded.metrics['recording']['complete']
    assert set(a) == set(b)
    for topic in ('/sonar/range', '/truth/odom', '/thruster/thrust'):   # the plant's counts
        assert len(a[topic]) == threaded.published[topic] == 120, topic
    for topic in a:
        # the same bytes in the same order as the recorder on the graph's executor records;
        # /diagnostics only by count: its timer-driven counters and the CDR padding after its
        # strings (uninitialised in rclpy's serialization) differ from run to run
        if topic == '/diagnostics':
            assert len(a[topic]) == len(b[topic])
        else:
            assert [m.data for m in a[topic]] == [m.data for m in b[topic]], topic
        logs = [m.log_time_ns for m in a[topic]]
        assert logs == sorted(logs), topic
    # every return but the first confirm_count - 1 gives an estimate (withheld until the fresh
    # filter is confirmed); a controller state per control tick out of failsafe
    confirm = ScreeningParams().confirm_count
    assert len(a['/range_estimate']) == 120 - (confirm - 1)
    assert len(a['/controller/state']) == 119 - threaded.metrics['failsafe_cycles']
