"""Metrics of ``auv-servo analyze`` from one bag's decoded series
(:class:`~auv_plant_sim.analysis.series.BagSeries`).

Settling time (in the band of :func:`~auv_plant_sim.metrics.step.settling_band`, its noise floor
from the ``/sonar/range`` variance), overshoot, steady-state error, IAE, propeller chatter,
the time in saturation (the commands at the limit the controller's ``/diagnostics`` report),
the estimate's error against truth (``/truth/odom`` at the estimate stamps), the closest true
approach to the target, the sonar returns accepted / rejected / invalid within the bag,
failsafe time, and the final online thruster-lag estimate when the bag has one. The setpoint
and the target position are derived from the bag unless given.

Step metrics are per setpoint segment (``segments``, :func:`~auv_plant_sim.metrics.step.
segment_metrics`) of the controller's setpoint history in the bag
(:func:`~auv_plant_sim.analysis.series.setpoint_history`; ``--setpoint`` gives one segment):
the top-level overshoot is the largest segment's, the IAE their sum and the settling time the
last segment's, measured from its start, as ``auv-servo run`` reports them. The keys are the
analyze names of the run-metrics schema (:mod:`auv_plant_sim.metrics.schema`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from auv_plant_sim.metrics.schema import LATE_WINDOW_S, schema_metrics
from auv_plant_sim.metrics.step import (estimate_errors, min_range, saturation_fraction,
                                        step_response_metrics)
from auv_sonar_servo.return_counts import COUNT_NAMES
from auv_plant_sim.analysis.series import AnalysisError, BagSeries, as_float, as_int

__all__ = ['LATE_WINDOW_S', 'clean_json', 'derive_target_position', 'derive_setpoint',
           'position_series', 'failsafe_time', 'compute_metrics']


def clean_json(v: Any) -> Any:
    """JSON-ready copy of ``v``: numpy scalars as Python ones, non-finite floats as None."""
    if isinstance(v, dict):
        return {k: clean_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [clean_json(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def derive_target_position(s: BagSeries) -> float | None:
    """Odom-frame target position: median of truth x + sonar range at the return stamps
    (target-frame position = -range), else truth x - estimate x at the estimate stamps."""
    if s.truth_t.size < 2:
        return None
    ok = (s.range_t >= s.truth_t[0]) & (s.range_t <= s.truth_t[-1]) & np.isfinite(s.range_z)
    if ok.sum() >= 3:
        truth = np.interp(s.range_t[ok], s.truth_t, s.truth_x)
        return float(np.median(truth + s.range_z[ok]))
    if s.est_t.size == 0:
        return None
    ok = (s.est_t >= s.truth_t[0]) & (s.est_t <= s.truth_t[-1]) & np.isfinite(s.est_x)
    if not ok.any():
        return None
    truth = np.interp(s.est_t[ok], s.truth_t, s.truth_x)
    return float(np.median(truth - s.est_x[ok]))


def derive_setpoint(s: BagSeries) -> tuple[float | None, str]:
    """The controller's final setpoint (target frame) and where it came from: the last of its
    setpoint history (:attr:`BagSeries.setpoint_history`), else derived."""
    if s.setpoint_history:
        return s.setpoint_history[-1][1], s.setpoint_history_source
    if s.setpoint_topic is not None and math.isfinite(s.setpoint_topic):
        return float(s.setpoint_topic), '/setpoint'
    sp = as_float(s.controller_last.get('setpoint_m'))
    if math.isfinite(sp):
        return sp, 'controller diagnostics'
    xe = s.state.get('x_err')
    if xe is not None and s.est_t.size >= 2 and s.state_t.size:
        ok = (s.state_t >= s.est_t[0]) & (s.state_t <= s.est_t[-1]) & np.isfinite(xe)
        if ok.any():
            est = np.interp(s.state_t[ok], s.est_t, s.est_x)
            return float(np.median(est - xe[ok])), 'estimate - x_err'
    return None, 'unknown'


def position_series(s: BagSeries, target: float | None) -> tuple[np.ndarray, np.ndarray, str]:
    """Times [s] and target-frame position [m] of the run: truth when ``target`` [m, odom] is
    known, else the estimate; and which (``'truth'`` / ``'estimate'``)."""
    if s.truth_t.size and target is not None:
        return s.truth_t, s.truth_x - target, 'truth'
    return s.est_t, s.est_x, 'estimate'


def failsafe_time(s: BagSeries) -> tuple[float, str]:
    """Time [s] the controller spent in failsafe (diagnostics level ERROR, else zero commands),
    and where it came from."""
    if s.controller_t.size >= 2:
        dt = np.diff(s.controller_t)
        err = s.controller_level[:-1] >= 2
        return float(np.sum(dt[err])), 'diagnostics'
    if s.cmd_t.size >= 2:
        dt = np.diff(s.cmd_t)
        return float(np.sum(dt[s.cmd[:-1] == 0.0])), 'zero commands'
    return 0.0, 'none'


def compute_metrics(s: BagSeries, *, setpoint: float | None = None,
                    target_position: float | None = None) -> dict[str, Any]:
    """Metrics of one decoded bag (see module docstring)."""
    if target_position is None:
        target_position = derive_target_position(s)
        target_src = 'derived from truth and estimate' if target_position is not None else None
    else:
        target_src = '--target-position'
    if setpoint is None:
        setpoint, sp_src = derive_setpoint(s)
        history = s.setpoint_history or None
    else:
        sp_src, history = '--setpoint', None
    t, x, pos_src = position_series(s, target_position)
    out: dict[str, Any] = {
        'bag': s.name, 'namespace': s.namespace, 'message_count': s.message_count,
        'setpoint_m': setpoint, 'setpoint_source': sp_src,
        'target_position_m': target_position, 'target_position_source': target_src,
        'position_source': pos_src,
    }
    var = s.range_var[np.isfinite(s.range_var) & (s.range_var >= 0.0)]
    noise_std = float(np.sqrt(np.median(var))) if var.size else 0.0
    m = None
    if t.size and setpoint is not None:
        m = step_response_metrics(t, x, setpoint, float(x[0]), late_window=LATE_WINDOW_S,
                                  noise_std=noise_std, setpoints=history)
        out.update({
            'initial_position_m': float(x[0]),
            'final_position_m': float(x[-1]),
            'steady_state_error_m': float(np.mean(x[t >= t[-1] - LATE_WINDOW_S]) - setpoint),
            'settling_band_rule': m['settling_band_rule'] + (
                ' from the /sonar/range variance' if m['settling_band_rule'] != '2 % of step'
                else ''),
        })
    elif t.size == 0:
        raise AnalysisError(f'{s.name}: no position data (/truth/odom or /range_estimate)')
    if pos_src == 'truth':
        out['min_range_m'] = min_range(x)
    if s.cmd_t.size:        # the commands' own stamps: the late window of the last command
        late = s.cmd_t >= s.cmd_t[-1] - LATE_WINDOW_S
        out['late_propeller_std_rad_s'] = float(np.std(s.cmd[late]))
        out['propeller_tv_rad_s'] = float(np.sum(np.abs(np.diff(s.cmd))))
        # one command per control tick; the limit as the controller reports it
        limit = as_float(s.controller_last.get('max_propeller_speed'))
        if math.isfinite(limit) and limit > 0.0:
            out['saturation_fraction'] = saturation_fraction(s.cmd, limit)
    if s.truth_t.size >= 2 and s.est_t.size and target_position is not None:
        ok = (s.est_t >= s.truth_t[0]) & (s.est_t <= s.truth_t[-1])
        if ok.any():
            tx = np.interp(s.est_t[ok], s.truth_t, s.truth_x) - target_position
            tv = np.interp(s.est_t[ok], s.truth_t, s.truth_v)
            out['estimate_rmse_m'], out['estimate_max_abs_error_m'] = estimate_errors(
                tx, s.est_x[ok])
            out['estimator'] = {
                'samples': int(ok.sum()),
                'velocity_rmse_m_s': float(np.sqrt(np.mean((s.est_v[ok] - tv) ** 2))),
            }
    last = s.estimator_last
    out['sonar'] = {
        # the estimator's counts of its per-return statuses (auv_sonar_servo.return_counts);
        # returns: those it took in, returns_in_bag: the /sonar/range messages recorded
        **{k: s.estimator_counts.get(k) for k in COUNT_NAMES},
        'returns_in_bag': int(s.range_t.size),
        'invalid_nonfinite': int(np.sum(~np.isfinite(s.range_z))),
        'counts_source': s.estimator_counts['source'],
        'node_total_accepted': as_int(last.get('accepted')),
        'last_nis': as_float(last.get('nis')),
        'gate_threshold': as_float(last.get('gate_threshold')),
    }
    ft, src = failsafe_time(s)
    out['failsafe_time_s'] = ft
    out['failsafe_source'] = src
    out['failsafe_cycles'] = as_int(s.controller_last.get('failsafe_cycles'))
    if s.lag_t.size:       # /controller/lag_estimate: only while the lag is estimated online
        out['thruster_tau_estimate_s'] = float(s.lag_tau[-1])
        out['thruster_tau_log_spread'] = float(s.lag_spread[-1])
    return clean_json(schema_metrics('analyze', m, **out))
