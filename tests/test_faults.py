"""Fault scenarios (config/scenarios/*.yaml) through the node graph on sim time, in one process.

Issue 5: under every fault the graph keeps control and loses nothing. Each scenario is run once
(module-scoped cache, ~1 s of wall time for 60 s of sim time) by a lockstep loop that logs, at
every sonar/control tick (20 Hz): ground truth in the target frame, the estimator's state and
covariance, its counters and /diagnostics status, the controller's failsafe state, integrator
and /diagnostics status, the command the plant holds, and the sonar message the plant just
published. Each run has its own rclpy Context (see conftest.py for the domain isolation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context

from auv_plant_sim.plant.node import WINDOW_FIELDS, flatten_windows
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.graph import Graph
from auv_msgs_util.ros_params import stamp_to_ns

pytestmark = pytest.mark.graph

SECTIONS = {'plant': 'plant_sim', 'sonar': 'plant_sim', 'estimator': 'range_estimator',
            'controller': 'sliding_mode_controller'}


@dataclass
class Log:
    """Per-tick histories of one graph run (arrays after ``finish``)."""

    scenario: Any
    cols: dict[str, list] = field(default_factory=dict)
    est_diag: list[DiagnosticStatus] = field(default_factory=list)
    ctl_diag: list[DiagnosticStatus] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    screened: dict[str, int] = field(default_factory=dict)
    received: int = 0
    processed: int = 0
    published: dict[str, int] = field(default_factory=dict)
    commands_published: int = 0

    def add(self, **row: Any) -> None:
        for k, v in row.items():
            self.cols.setdefault(k, []).append(v)

    def finish(self) -> 'Log':
        self.cols = {k: np.asarray(v) for k, v in self.cols.items()}
        return self

    def __getattr__(self, name: str) -> np.ndarray:
        cols = self.__dict__.get('cols', {})
        if name in cols:
            return cols[name]
        raise AttributeError(name)


def est_values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def run_logged(name: str) -> Log:
    """Run scenario ``name`` through the graph in lockstep and log every 20 Hz tick."""
    sc = load_scenario(name)
    ctx = Context()
    rclpy.init(context=ctx)
    graph = Graph(sc, context=ctx)
    plant, est, ctl = graph.plant, graph.estimator, graph.controller
    log = Log(sc)
    events = sorted(sc.events, key=lambda e: e['t'])
    steps = int(round(sc.duration_s * sc.plant_rate_hz))
    assert plant.sonar_div == graph.control_div, 'the log assumes sonar rate == control rate'
    # count the commands the controller publishes (every control cycle publishes one)
    published_commands = [0]
    orig_publish = ctl.command_pub.publish

    def counting_publish(msg: Any) -> None:
        published_commands[0] += 1
        orig_publish(msg)

    ctl.command_pub.publish = counting_publish
    try:
        plant.publish_clock_now()
        for _ in range(steps):
            sim_t = plant.sim_time_s
            while events and events[0]['t'] <= sim_t + 1e-12:
                event = events.pop(0)
                for section, values in event.items():
                    if section in SECTIONS:
                        values = {k: flatten_windows(v) if k in WINDOW_FIELDS else v
                                  for k, v in values.items()}
                        graph.set_parameters(SECTIONS[section], values)
            tick = plant.step_count % plant.sonar_div == 0
            truth = plant.position - plant.sonar.params.target_position
            graph.step_sim()
            if not tick:
                continue
            # after step_sim: the return at sim_t was filtered, the command for
            # [sim_t, sim_t + period) is held by the plant (control ticks after t = 0)
            rmsg = plant._range_msg
            out = ctl.controller
            log.add(t=sim_t, truth=truth, est_x=-float(est.estimator.range),
                    est_v=-float(est.estimator.range_rate),
                    P00=float(est.estimator.P[0, 0]), nis=float(est.estimator.last_nis),
                    consecutive=int(est.estimator.consecutive_rejects),
                    rejected=int(est.estimator.counts['rejected']),
                    reacquired=int(est.estimator.counts['reacquired']),
                    invalid=int(est.estimator.counts['invalid']),
                    proc_count=est.processed, recv_count=est.received,
                    out_of_order=est.screened['out_of_order'],
                    z=float(out.z), failsafe=ctl.failsafe_reason is not None,
                    saturated=bool(ctl.last_output.saturated) if ctl.last_output is not None
                    else False,
                    n_cmd=plant.active_command(), n_sent=float(ctl._command_msg.velocity[0])
                    if len(ctl._command_msg.velocity) else 0.0,
                    range_msg=float(rmsg.range), range_min=float(rmsg.min_range),
                    range_max=float(rmsg.max_range),
                    range_stamp=stamp_to_ns(rmsg.header.stamp),
                    setpoint=float(ctl.setpoint))
            log.est_diag.append(est.diagnostic_status())
            log.ctl_diag.append(ctl.diagnostic_status())
        log.counts = {k: int(v) for k, v in est.estimator.counts.items()}
        log.screened = dict(est.screened)
        log.received, log.processed = est.received, est.processed
        log.published = dict(plant.published)
        log.commands_published = published_commands[0]
    finally:
        graph.close()
        rclpy.try_shutdown(context=ctx)
    return log.finish()


_CACHE: dict[str, Log] = {}


@pytest.fixture(scope='module')
def runs():
    """Scenario name -> Log, each scenario run at most once per module."""
    def get(name: str) -> Log:
        if name not in _CACHE:
            _CACHE[name] = run_logged(name)
        return _CACHE[name]
    yield get
    _CACHE.clear()


def rmse(log: Log, t_from: float = 1.0) -> float:
    ok = log.t >= t_from
    return float(np.sqrt(np.mean((log.est_x[ok] - log.truth[ok]) ** 2)))


def err(log: Log) -> np.ndarray:
    return log.truth - log.setpoint


# -- the fault-free baseline --------------------------------------------------------------
def test_baseline_paper_step_is_clean(runs):
    base = runs('paper_step')
    assert base.counts['rejected'] == 0 and base.counts['invalid'] == 0
    assert not base.failsafe[base.t > 1.0].any()
    assert abs(err(base)[-1]) < 0.05
    assert rmse(base) < 0.1


# -- sonar_spikes -------------------------------------------------------------------------
def test_spikes_are_rejected_by_the_gate_with_nis_above_it(runs):
    log = runs('sonar_spikes')
    assert log.counts['rejected'] > 20                       # ~5 % of 1200 returns
    assert log.counts['reacquired'] == 0                      # isolated spikes never re-acquire
    newly_rejected = np.diff(log.rejected, prepend=0) > 0
    gates = {float(est_values(d)['gate_threshold']) for d in log.est_diag}
    assert gates == {10.83}
    # the NIS reported on /diagnostics at every rejected return is above the gate ...
    nis_diag = np.array([float(est_values(d)['nis']) for d in log.est_diag])
    assert newly_rejected.sum() == log.counts['rejected']
    assert np.all(nis_diag[newly_rejected] > 10.83)
    # ... and the return itself was a spike: range far above the truth
    spike_size = log.range_msg[newly_rejected] - (-log.truth[newly_rejected])
    assert np.all(spike_size > 0.5)
    # the rejection shows as WARN on the estimator's diagnostics at that moment
    levels = np.array([d.level for d in log.est_diag])
    assert np.all(levels[newly_rejected] == DiagnosticStatus.WARN)
    assert all('rejected by the gate' in log.est_diag[i].message
               for i in np.flatnonzero(newly_rejected))


def test_spike_position_rmse_within_1p5x_of_fault_free(runs):
    base, spikes = runs('paper_step'), runs('sonar_spikes')
    r0, r1 = rmse(base), rmse(spikes)
    assert r1 <= 1.5 * r0, (r0, r1)
    # and control is unaffected: settled at the setpoint
    assert abs(err(spikes)[-1]) < 0.05
    assert np.max(np.abs(err(spikes)[spikes.t > 20.0])) < 0.15


# -- bad_ranges ---------------------------------------------------------------------------
def test_invalid_values_never_reach_the_filter(runs):
    log = runs('bad_ranges')
    c = log.counts
    bad = ~((log.range_min <= log.range_msg) & (log.range_msg <= log.range_max))  # NaN -> bad
    assert bad.sum() > 50
    assert c['invalid'] == int(bad.sum())                     # every bad value counted invalid
    assert c['invalid'] > 0
    # accepted + initialised + re-acquired + rejected + invalid = processed = received
    assert (c['accepted'] + c['initialized'] + c['reacquired'] + c['rejected'] + c['invalid']
            == log.processed == log.received == log.published['/sonar/range'])
    # the state stayed finite at every tick and is never moved by a bad value
    assert np.all(np.isfinite(log.est_x)) and np.all(np.isfinite(log.P00))
    assert np.all(np.isfinite(log.n_cmd))
    invalid_step = np.diff(log.invalid, prepend=0) > 0
    assert np.array_equal(invalid_step, bad)
    assert rmse(log) < 0.1
    assert abs(err(log)[-1]) < 0.05
    assert not log.failsafe[log.t > 1.0].any()


# -- sonar_dropout ------------------------------------------------------------------------
def test_dropout_grows_covariance_then_failsafe_then_recovery_without_jump(runs):
    log = runs('sonar_dropout')
    t, P00, fs = log.t, log.P00, log.failsafe
    # 3 s dropout 30..33 s: the prediction-only covariance grows monotonically until it
    # reaches the cap max_range_variance (100 m^2 by default)
    during = (t >= 30.0) & (t < 33.0)
    cap = 100.0
    growth = np.diff(P00[during])
    below_cap = P00[during][:-1] < cap - 1e-9
    assert np.all(growth[below_cap] > 0)
    assert np.all(np.abs(growth[~below_cap]) < 1e-9)
    before = P00[np.searchsorted(t, 29.95)]
    assert P00[np.flatnonzero(during)[-1]] == pytest.approx(cap)
    assert P00[np.searchsorted(t, 30.5)] > 10 * before
    sc = log.scenario
    coast, timeout = sc.coast_timeout_s, sc.estimate_timeout_s
    confirm_s = (sc.screening.confirm_count - 1) / sc.sonar_rate_hz
    # the estimate is withheld after coast_timeout_s and the controller times out
    # estimate_timeout_s later; after the dropout the filter, stale, starts afresh and its
    # estimate is withheld until confirm_count returns confirm it
    for start, end in ((20.0, 20.5), (30.0, 33.0)):
        fs_idx = np.flatnonzero(fs & (t > start - 1.0) & (t < end + 2.0))
        t_fs0, t_fs1 = t[fs_idx[0]], t[fs_idx[-1]]
        assert start + coast + timeout - 0.06 <= t_fs0 <= start + coast + timeout + 0.11, t_fs0
        assert end + confirm_s - 0.06 <= t_fs1 <= end + confirm_s + 0.11, t_fs1
        assert np.all(fs[fs_idx[0]:fs_idx[-1] + 1])
    assert not fs[(t > 1.0) & (t < 20.0)].any()
    assert np.all(fs[fs_idx[0]:fs_idx[-1] + 1])
    # failsafe: zero command held by the plant, ERROR on the controller's diagnostics
    in_fs = fs_idx
    assert np.all(log.n_cmd[in_fs] == 0.0)
    assert all(log.ctl_diag[i].level == DiagnosticStatus.ERROR
               and 'failsafe' in log.ctl_diag[i].message for i in in_fs)
    # the estimator itself reports ERROR (estimate withheld) while no return is accepted
    assert any(log.est_diag[i].level >= DiagnosticStatus.ERROR for i in in_fs)
    # integrator not wound up: z constant through the failsafe
    assert np.ptp(log.z[in_fs]) == 0.0
    # recovery: the drift accumulated in failsafe bounds the post-recovery excursion
    e = err(log)
    after = t > t_fs1
    drift = abs(e[fs_idx[-1] + 1])
    assert drift > 0.5                                        # the current really pushed it
    assert np.max(np.abs(e[after])) <= drift + 0.35, (np.max(np.abs(e[after])), drift)
    assert not fs[after].any()
    settle = t > t_fs1 + 12.0
    assert np.max(np.abs(e[settle])) < 0.1
    assert abs(e[-1]) < 0.05
    # no command jump at recovery beyond the limit
    assert np.all(np.abs(log.n_cmd) <= 400.0 + 1e-9)


# -- target_moved -------------------------------------------------------------------------
def test_target_jump_is_reacquired_within_reacquire_count(runs):
    log = runs('target_moved')
    reacquire_count = log.scenario.estimator.reacquire_count
    assert log.counts['reacquired'] >= 1
    t = log.t
    after = t >= 30.0
    first_re = np.flatnonzero(np.diff(log.reacquired, prepend=0) > 0)
    assert first_re.size == 1
    i = first_re[0]
    assert t[i] >= 30.0
    # consecutive rejections just before the re-acquisition: reacquire_count - 1
    assert log.consecutive[i - 1] == reacquire_count - 1
    assert log.rejected[i] - log.rejected[np.flatnonzero(after)[0] - 1] == reacquire_count - 1
    assert t[i] - 30.0 <= reacquire_count / log.scenario.sonar_rate_hz + 1e-9
    # after re-acquisition the estimate follows the new target range
    assert abs(log.est_x[i] - log.truth[i]) < 0.5
    # and the vehicle settles at the same stand-off from the moved target
    e = err(log)
    assert abs(e[np.flatnonzero(after)[0]]) > 1.5              # the jump was real (2 m)
    assert np.max(np.abs(e[t > 50.0])) < 0.1
    assert abs(e[-1]) < 0.05


# -- frozen_sonar -------------------------------------------------------------------------
def test_frozen_sonar_is_flagged_then_clears(runs):
    log = runs('frozen_sonar')
    t = log.t
    frozen_count = 10
    flagged = np.array([d.level == DiagnosticStatus.WARN and 'frozen' in d.message
                        for d in log.est_diag])
    flag_value = np.array([est_values(d)['frozen'] == 'True' for d in log.est_diag])
    assert np.array_equal(flagged, flag_value)
    # frozen from 25 s: flagged once frozen_count identical returns arrived, until 28 s
    window = (t >= 25.0 + frozen_count / 20.0) & (t < 28.0)
    assert flagged[window].all()
    assert not flagged[(t < 25.0) | (t >= 28.0)].any()
    # OK ("tracking") again once the filter has caught up after the window
    late = t > 30.0
    assert all(log.est_diag[i].level == DiagnosticStatus.OK for i in np.flatnonzero(late))
    # the loop survives and settles again
    assert abs(err(log)[-1]) < 0.05
    assert np.max(np.abs(err(log)[t > 45.0])) < 0.1


# -- stamp_disorder -----------------------------------------------------------------------
def test_stamp_disorder_screened_and_control_unaffected(runs):
    log, base = runs('stamp_disorder'), runs('paper_step')
    stamps = log.range_stamp
    newest = np.maximum.accumulate(stamps)
    disorder = np.zeros(stamps.size, dtype=bool)
    disorder[1:] = stamps[1:] <= newest[:-1]                  # duplicate or backwards
    assert disorder.sum() > 50
    assert log.screened['out_of_order'] == int(disorder.sum())
    # never processed: processed + screened = received
    assert log.processed + log.screened['out_of_order'] == log.received
    step_processed = np.diff(log.proc_count, prepend=0) > 0
    assert not np.any(step_processed & disorder)
    assert np.all(step_processed[~disorder])
    assert log.counts['rejected'] == 0 and log.counts['invalid'] == 0
    assert not log.failsafe[log.t > 1.0].any()
    assert abs(err(log)[-1] - err(base)[-1]) < 0.03
    assert np.max(np.abs(err(log)[log.t > 20.0])) < 0.15
    assert rmse(log) < 1.5 * rmse(base)


# -- thruster_saturation ------------------------------------------------------------------
def test_saturation_limits_command_freezes_integrator_and_converges(runs):
    log = runs('thruster_saturation')
    limit = log.scenario.controller.max_propeller_speed
    assert limit == 150.0
    assert np.max(np.abs(log.n_cmd)) <= limit + 1e-9
    assert np.max(np.abs(log.n_sent)) <= limit + 1e-9
    sat = log.saturated
    assert sat.sum() >= 5                                      # the transient does saturate
    assert np.max(np.abs(log.n_cmd)) == pytest.approx(limit)
    # integrator frozen on every saturated cycle (z unchanged from the previous tick)
    idx = np.flatnonzero(sat[1:]) + 1
    assert np.all(log.z[idx] == log.z[idx - 1])
    assert np.any(log.z[~sat] != 0.0)                         # and integrates otherwise
    warn = [log.ctl_diag[i] for i in np.flatnonzero(sat)]
    assert all(d.level == DiagnosticStatus.WARN and 'saturated' in d.message for d in warn)
    assert abs(err(log)[-1]) < 0.05
    # at 150 rad/s the thruster barely holds the -1.22 m/s current: the noise keeps
    # saturating ~10 % of the steady-state cycles, so the band is wider than fault-free
    assert np.max(np.abs(err(log)[log.t > 30.0])) < 0.2


# -- current_step -------------------------------------------------------------------------
def test_current_step_recovered_by_integral_action(runs):
    log = runs('current_step')
    t, e = log.t, err(log)
    assert abs(e[np.searchsorted(t, 29.9)]) < 0.1
    assert np.max(np.abs(e[(t > 30.0) & (t < 40.0)])) > 0.1      # the step disturbs
    assert np.max(np.abs(e[t > 45.0])) < 0.1
    assert abs(e[-1]) < 0.05
    # the integrator moved to a new equilibrium that absorbs the current change
    z_before = log.z[np.searchsorted(t, 29.9)]
    assert abs(log.z[-1] - z_before) > 0.1
    assert not log.failsafe[t > 1.0].any()


# -- every scenario: the controller keeps its period and nothing is lost ------------------
@pytest.mark.parametrize('name', ['sonar_spikes', 'bad_ranges', 'sonar_dropout',
                                  'frozen_sonar', 'stamp_disorder', 'thruster_saturation',
                                  'current_step', 'target_moved'])
def test_every_return_is_accounted_for_and_control_keeps_its_period(runs, name):
    log = runs(name)
    c = log.counts
    assert log.received == log.published['/sonar/range']
    screened = sum(log.screened.values())
    assert log.processed + screened == log.received
    assert sum(c.values()) == log.processed
    ticks = int(round(log.scenario.duration_s * log.scenario.control_rate_hz))
    # one command per control tick (the first at t = 0 is the 'no estimate yet' failsafe)
    assert abs(log.commands_published - ticks) <= 1, (log.commands_published, ticks)
    assert np.all(np.isfinite(log.n_cmd))
    assert math.isfinite(log.truth[-1])


def test_frozen_is_invalid_makes_the_filter_coast_and_the_controller_fail_safe():
    """Opt-in: with frozen_is_invalid the repeated returns are invalid, like a dropout."""
    import rclpy as _rclpy
    from rclpy.context import Context as _Context

    from auv_plant_sim.scenario.model import load_scenario as _load
    from auv_plant_sim.graph.graph import Graph as _Graph

    sc = _load('frozen_sonar').replace(duration_s=40.0)
    ctx = _Context()
    _rclpy.init(context=ctx)
    try:
        graph = _Graph(sc, context=ctx)
        graph.set_parameters('range_estimator', {'frozen_is_invalid': True})
        plant, est, ctl = graph.plant, graph.estimator, graph.controller
        failsafe_times, invalid_before = [], None
        try:
            plant.publish_clock_now()
            while plant.sim_time_s < sc.duration_s:
                graph.step_sim()
                if invalid_before is None and plant.sim_time_s >= 25.0:
                    invalid_before = int(est.estimator.counts['invalid'])
                if ctl.failsafe_reason is not None and plant.sim_time_s > 5.0:
                    failsafe_times.append(plant.sim_time_s)
            invalid = int(est.estimator.counts['invalid']) - invalid_before
            final = plant.position - sc.sonar.target_position - sc.setpoint_m
        finally:
            graph.close()
    finally:
        _rclpy.try_shutdown(context=ctx)
    # 3 s frozen at 20 Hz: the first frozen_count - 1 repeats are still used, the rest invalid
    assert 45 <= invalid <= 60
    assert failsafe_times and 25.0 < failsafe_times[0] < 28.0 and failsafe_times[-1] < 29.0
    assert abs(final) < 0.1
