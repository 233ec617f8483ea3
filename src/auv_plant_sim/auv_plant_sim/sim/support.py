"""What the compiled engine (:mod:`auv_plant_sim.sim.compiled`) runs, and why not otherwise.

Light: numpy and the scenario's own types only, no numba, so the engine choice of
:func:`auv_plant_sim.sim.engine.simulate` and a sweep's report of the engine that ran its chunks
(``summary.json``) cost no numba import where the compiled engine is not used.
"""

from __future__ import annotations

from typing import Any, Collection

import numpy as np

from auv_plant_sim.plant.sonar_latency import has_latency

__all__ = ['COMPILED_EVENT_FIELDS', 'HISTORIES', 'compiled_events', 'unsupported']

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
        (s.spike_probability > 0.0, 'sonar spikes'),
        (s.dropout_probability > 0.0, 'random sonar dropouts'),
        (s.bad_value_probability > 0.0, 'bad sonar values'),
        (s.stamp_disorder_probability > 0.0, 'stamp disorder'),
        (has_latency(s), 'sonar latency'),
        (c.latency_horizon_s > 0.0, 'the latency predictor'),
        (bool(np.any(np.asarray(c.setpoint_rate_limit) > 0.0)), 'a setpoint rate limit'),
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
