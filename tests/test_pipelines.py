"""The pure pipelines (no rclpy): one implementation per rule, batch-shaped.

A batch pipeline must decide every element exactly as a pipeline of batch shape () stepping
that element alone (the node's case), also when elements disagree about screening.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from auv_msgs_util.errors import UserError
from auv_plant_sim.plant.dynamics import (NO_COMMAND_NS, SurgeParams, held_command, substeps_for,
                                          surge_step)
from auv_sonar_servo.controller_pipeline import (NO_ESTIMATE_NS, ControllerPipeline,
                                                 failsafe_reason)
from auv_sonar_servo.estimator_pipeline import (ACCEPTED, FLOOD, FOREIGN, INVALID,
                                                OUT_OF_ORDER, EstimatorPipeline,
                                                ScreeningParams, SonarReturn)
from auv_sonar_servo.range_estimator import RangeEstimatorParams
from auv_sonar_servo.sliding_mode import SlidingModeParams

PERIOD_NS = 50_000_000


def _streams(n: int, seed: int = 4):
    """Per-element returns with every fault: disorder, floods, foreign types, bad values."""
    rng = np.random.default_rng(seed)
    B = 4
    stamps = np.zeros((n, B), dtype=np.int64)
    ranges = 5.0 + 0.05 * rng.standard_normal((n, B))
    kinds = np.zeros((n, B), dtype=np.int64)
    for b in range(B):
        t = 0
        for k in range(n):
            t += PERIOD_NS
            stamps[k, b] = t
    stamps[::7, 1] -= 2 * PERIOD_NS                     # out of order
    stamps[::5, 2] -= PERIOD_NS - 1_000_000             # 1 ms after the previous: a flood
    kinds[::3, 3] = 1                                   # INFRARED: foreign
    ranges[::11, 0] = np.nan
    ranges[::13, 1] = 70.0                              # above the message's max_range
    ranges[::9, 2] = ranges[::9, 2] + 3.0               # spikes: rejected
    ranges[40:60, 3] = ranges[40, 3]                    # frozen
    return stamps, ranges, kinds


@pytest.mark.pure
def test_batch_pipeline_equals_one_pipeline_per_element():
    params = RangeEstimatorParams(process_noise=10.0, measurement_noise=0.00774)
    screen = ScreeningParams(frozen_is_invalid=True, coast_timeout_s=0.3)
    stamps, ranges, kinds = _streams(120)
    batch = EstimatorPipeline(params, screen, (4,))
    single = [EstimatorPipeline(params, screen) for _ in range(4)]
    seen = set()
    for k in range(len(stamps)):
        res = batch.step(SonarReturn(stamps[k], ranges[k], 0.1, 50.0, 'sonar', kinds[k]))
        for b, pipe in enumerate(single):
            one = pipe.step(SonarReturn(int(stamps[k, b]), float(ranges[k, b]), 0.1, 50.0,
                                        'sonar', int(kinds[k, b])))
            assert int(one.status) == int(res.status[b]), (k, b)
            assert bool(one.publish) == bool(res.publish[b])
            assert pipe.estimator.x.tolist() == batch.estimator.x[b].tolist()
            seen.add(int(one.status))
    assert {ACCEPTED, INVALID, FOREIGN, OUT_OF_ORDER, FLOOD} <= seen
    for name, counts in batch.counts.items():
        assert counts.tolist() == [int(p.counts[name]) for p in single], name
    assert batch.counts['out_of_order'][1] > 0 and batch.counts['flood'][2] > 0
    assert batch.counts['foreign'][3] == 40
    assert not bool(np.all(batch.counts['published'] == batch.counts['processed']))


@pytest.mark.pure
def test_validity_uses_the_messages_own_interval_and_coast_withholds():
    pipe = EstimatorPipeline(RangeEstimatorParams(),
                             ScreeningParams(coast_timeout_s=0.1, confirm_count=1))
    ok = pipe.step(SonarReturn(PERIOD_NS, 5.0, 0.1, 50.0))
    assert bool(ok.publish)
    for k, r in enumerate((0.05, 60.0, math.inf), start=2):   # outside [0.1, 50]: invalid
        res = pipe.step(SonarReturn(k * PERIOD_NS, r, 0.1, 50.0))
        assert int(res.status) == INVALID
        assert bool(res.publish) == ((k - 1) * PERIOD_NS * 1e-9 <= 0.1)
    assert pipe.filter_counts()['invalid'] == 3


@pytest.mark.pure
def test_foreign_frame_is_screened_before_the_filter():
    pipe = EstimatorPipeline(RangeEstimatorParams(), ScreeningParams(expected_frame_id='sonar'))
    res = pipe.step(SonarReturn(PERIOD_NS, 5.0, 0.1, 50.0, 'sonar_link', 0))
    assert int(res.status) == FOREIGN and not bool(pipe.estimator.initialized)
    assert int(pipe.counts['foreign']) == 1 and int(pipe.counts['processed']) == 0


@pytest.mark.pure
def test_controller_failsafe_holds_the_integrator_and_batch_equals_single():
    params = SlidingModeParams(setpoint_rate_limit=0.3)
    batch = ControllerPipeline(params, 0.05, 0.5, (2,))
    single = [ControllerPipeline(params, 0.05, 0.5) for _ in range(2)]
    stamp = np.array([0, 0], dtype=np.int64)
    for k in range(1, 80):
        now = k * PERIOD_NS
        x = np.array([-4.0 + 0.01 * k, -5.0])
        stamp = np.array([now, now if k < 30 or k > 50 else stamp[1]], dtype=np.int64)
        res = batch.step(now, stamp, x, np.zeros(2), -2.0)
        for b, pipe in enumerate(single):
            z_before = float(pipe.controller.z)
            one = pipe.step(now, int(stamp[b]), float(x[b]), 0.0, -2.0)
            assert float(one.n) == float(res.n[b])
            assert float(pipe.controller.z) == float(batch.controller.z[b])
            if not bool(one.ok):
                assert float(one.n) == 0.0 and float(pipe.controller.z) == z_before
    assert failsafe_reason(10**9, None, 0.0, 0.0, 0.5) == 'no estimate yet'
    assert failsafe_reason(10**9, 0, -2.0, 0.0, 0.5).startswith('estimate is 1.000 s old')
    assert failsafe_reason(10**9, 10**9, math.nan, 0.0, 0.5) == 'estimate is not finite'
    assert failsafe_reason(10**9, 10**9, -2.0, 0.0, 0.5) is None
    assert not bool(ControllerPipeline(params, 0.05).step(PERIOD_NS, NO_ESTIMATE_NS, 0.0, 0.0,
                                                          -2.0).ok)


@pytest.mark.pure
def test_plant_command_timeout_and_substeps():
    assert held_command(100.0, None, 10**9, 1.0) == 0.0
    assert held_command(100.0, 0, 10**9, 1.0) == 100.0
    assert held_command(100.0, 0, 10**9 + 1, 1.0) == 0.0
    batch = held_command(np.array([1.0, 2.0, 3.0]), np.array([0, NO_COMMAND_NS, 0]),
                         10**9, np.array([1.0, 1.0, 0.5]))
    assert batch.tolist() == [1.0, 0.0, 0.0]
    p = SurgeParams()
    state = np.array([0.0, 0.5, 0.0])
    assert substeps_for(state, p, 0.01) == 1
    fast = p.replace(alpha=10.0)
    assert substeps_for(state, fast, 0.5) > 1
    assert substeps_for(np.array([[0.0, 0.5, 0.0], [0.0, 500.0, 0.0]]), p, 0.01) > 1
    assert np.all(np.isfinite(surge_step(state, 400.0, fast, 0.5,
                                         substeps=substeps_for(state, fast, 0.5))))


@pytest.mark.pure
def test_core_validation_errors_are_user_errors():
    with pytest.raises(UserError, match='phi'):
        SlidingModeParams(phi=-1.0)
    with pytest.raises(UserError, match='frozen_count'):
        ScreeningParams(frozen_count=1)
    assert issubclass(UserError, ValueError)


@pytest.mark.process
def test_importing_the_pipelines_does_not_import_rclpy():
    code = ('import sys, auv_sonar_servo.estimator_pipeline, auv_sonar_servo.controller_pipeline,'
            ' auv_plant_sim.plant.dynamics; sys.exit("rclpy" in sys.modules)')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0
