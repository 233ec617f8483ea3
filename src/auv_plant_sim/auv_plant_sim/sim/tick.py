"""The order of one plant tick, declared once: every engine (the numpy batch loop, the compiled
loop) steps ``k = 0 .. steps`` and at each tick ``t_k = k / plant_rate_hz`` runs, in
:data:`TICK_ORDER`:

1. ``events``: the scenario's timed events due at ``t_k`` (:func:`event_due`) apply;
2. ``sonar``: on a sonar tick (:func:`sonar_due`) the sonar measures and the return goes through
   the estimator;
3. ``control``: on a control tick (:func:`control_due`, the first one control period in, like a
   ROS timer) the controller commands from the newest estimate;
4. ``record``: the tick's sample is stored;
5. ``plant``: unless it is the final sample (:func:`plant_due`), the plant advances to
   ``t_{k+1}`` with the held command.

The node graph (:mod:`auv_plant_sim.graph`) follows the same order in lockstep on sim time. The
rules are plain integer arithmetic, so the compiled loop runs these texts under numba.
"""

from __future__ import annotations

__all__ = ['EVENT_TOLERANCE_S', 'TICK_ORDER', 'event_due', 'sonar_due', 'control_due',
           'control_ticks', 'plant_due', 'on_period']

TICK_ORDER = ('events', 'sonar', 'control', 'record', 'plant')
#: An event this long [s] after a tick's time is due at that tick (float time axes).
EVENT_TOLERANCE_S = 1e-12


def event_due(t_event: float, t: float) -> bool:
    """Whether a scenario event at ``t_event`` [s] is due at the tick at ``t`` [s]: it applies
    at the first tick at or after its time, to :data:`EVENT_TOLERANCE_S`."""
    return t_event <= t + EVENT_TOLERANCE_S


def sonar_due(k: int, steps: int, sonar_div: int) -> bool:
    """Whether tick ``k`` of ``steps`` has a sonar return (every ``sonar_div`` ticks from 0; the
    final sample only records the state)."""
    return k % sonar_div == 0 and k < steps


def control_due(k: int, steps: int, control_div: int) -> bool:
    """Whether tick ``k`` of ``steps`` is a control tick (every ``control_div`` ticks, the first
    one period in, like a ROS timer; none at the final sample)."""
    return k % control_div == 0 and 0 < k < steps


def control_ticks(size: int, control_div: int, delay: int = 0) -> slice:
    """The samples of the control ticks in a history of ``size`` samples at every plant tick,
    as a slice (a strided view, no copy): every ``control_div`` samples from the first one
    period in, none at the final sample (:func:`control_due` over a history), each
    ``delay`` samples later (1: a command sampled before the plant step that applies it)."""
    return slice(control_div + delay, max(size - 1, 0) + delay, control_div)


def plant_due(k: int, steps: int) -> bool:
    """Whether the plant advances after tick ``k`` of ``steps`` (all but the final sample)."""
    return k < steps


def on_period(k: int, div: int) -> bool:
    """Whether tick ``k`` starts a period of ``div`` ticks (a rate-recorded history's row)."""
    return k % div == 0
