"""What the compiled engine (:mod:`auv_plant_sim.sim.compiled`) runs, and why not otherwise;
the schedule of the scenario events it applies.

Light: numpy and the scenario's own types only, no numba, so the engine choice of
:func:`auv_plant_sim.sim.engine.simulate` and a sweep's report of the engine that ran its chunks
(``summary.json``) cost no numba import where the compiled engine is not used.
"""

from __future__ import annotations

from typing import Any, Collection

import math

import numpy as np

from auv_plant_sim.plant.dynamics import speed_floor
from auv_plant_sim.plant.sonar_latency import has_latency
from auv_plant_sim.sim.tick import event_due

__all__ = ['COMPILED_EVENT_FIELDS', 'HISTORIES', 'compiled_events', 'event_schedule',
           'unsupported']

#: What a scenario event may change in the compiled engine: the setpoint, and these fields.
COMPILED_EVENT_FIELDS = {'plant': ('current',), 'sonar': ('target_position',)}

#: Histories the compiled loop keeps, in the order of its ``hist`` argument (``d_hat`` and
#: ``tau_estimate`` are NaN throughout without the beyond-the-paper features).
HISTORIES = ('x', 'xdot', 'thrust', 'setpoint', 'x_est', 'xdot_est', 'x_est_std',
             'range_measured', 'nis', 'n', 'sigma', 'lambda1_x_err', 'lambda2_z', 'z',
             'switching')


def compiled_events(events: Any) -> bool:
    """True when every event of ``events`` changes only what the compiled engine applies
    (``setpoint_m`` and :data:`COMPILED_EVENT_FIELDS`), each to one value for the batch."""
    for event in events:
        for key, value in event.items():
            if key in ('t', 'setpoint_m'):
                continue
            allowed = COMPILED_EVENT_FIELDS.get(key)
            if allowed is None or not set(value) <= set(allowed) or any(
                    np.ndim(v) for v in value.values()):
                return False
        if np.ndim(event.get('setpoint_m', 0.0)):
            return False
    return True


def unsupported(scenario: Any, record: bool | Collection[str] = True) -> str | None:
    """Why ``scenario`` (with ``simulate``'s ``record``) needs the numpy path, the features in
    a few words separated by commas; None when the compiled engine runs it."""
    sc = scenario
    s, c = sc.sonar, sc.controller
    reasons = [
        (record is True, 'full histories (record=True)'),
        (not compiled_events(sc.events),
         'events changing more than setpoint_m, plant.current and sonar.target_position'),
        (s.noise_model not in ('uniform', 'gaussian', 'none'), f'noise_model {s.noise_model}'),
        (s.noise_model == 'gaussian' and (s.spike_probability > 0.0
                                          or s.dropout_probability > 0.0),
         'sonar spikes or random dropouts with gaussian noise'),
        (s.bad_value_probability > 0.0, 'bad sonar values'),
        (s.stamp_disorder_probability > 0.0, 'stamp disorder'),
        (has_latency(s), 'sonar latency'),
        (c.latency_horizon_s > 0.0, 'the latency predictor'),
        (bool(c.beyond_paper), 'the beyond-the-paper controller features'),
        (s.quality_model != 'none', 'the sonar quality model'),
        (bool(s.multipath_windows), 'sonar multipath windows'),
        (sc.estimator is not None and (sc.estimator.uses_variance
                                       or sc.estimator.multipath_check),
         'the estimator\'s signal-quality or multipath rules'),
    ]
    if not isinstance(record, bool):
        extra = sorted(set(record) - set(HISTORIES) - {'d_hat', 'tau_estimate'})
        reasons.append((bool(extra), f'histories {extra}'))
    found = [why for bad, why in reasons if bad]
    return ', '.join(found) if found else None


def event_schedule(events: Any, dt: float, steps: int, plant_max_speed: Any = None,
                   beta: Any = None, alpha: Any = None) -> tuple[np.ndarray, ...]:
    """The events the compiled loop applies (:func:`compiled_events`), in the numpy path's
    order (by time, stably) and at its tick, the first ``k`` where it is
    :func:`~auv_plant_sim.sim.tick.event_due` at ``k dt``.

    Returns the tick indices, the new setpoints [m] and currents [m/s], each vehicle's speed
    floor [m/s] with that current (:func:`~auv_plant_sim.plant.dynamics.speed_floor` of the
    per-vehicle ``plant_max_speed``, ``beta`` and ``alpha``, one array each; shape (events,
    vehicles), zero width without them) and the new target positions [m]; NaN where an event
    leaves a value unchanged. Events after the last tick (``steps``) are left out.
    """
    ticks, values = [], []
    for e in sorted(events, key=lambda e: e['t']):
        k = max(0, int(math.floor(e['t'] / dt)) - 1)
        while not event_due(e['t'], k * dt):
            k += 1
        if k > steps:
            continue
        ticks.append(k)
        values.append((float(e.get('setpoint_m', math.nan)),
                       float(e.get('plant', {}).get('current', math.nan)),
                       float(e.get('sonar', {}).get('target_position', math.nan))))
    table = np.array(values, dtype=float).reshape(-1, 3)
    size = 0 if plant_max_speed is None else int(np.size(plant_max_speed))
    floors = np.zeros((len(ticks), size))
    for i, current in enumerate(table[:, 1]):
        if size and not math.isnan(current):     # as the vehicle parameters have it
            floors[i] = speed_floor(np.full(size, current), plant_max_speed, beta, alpha)
    return (np.array(ticks, dtype=np.int64), table[:, 0].copy(), table[:, 1].copy(), floors,
            table[:, 2].copy())
