"""The stand-off rule for commanded positions, and the optional setpoint rate limit (pure).

The controller works in the target-fixed frame: ``x = 0`` is the sonar target itself and the
vehicle sits at ``x = -range``. A commanded position is therefore only safe as a *stand-off* in
front of the target, inside the interval the sonar can measure. :func:`check_setpoint` is the one
copy of that rule; the controller node (``setpoint`` parameter, ``/setpoint`` topic), the batch
simulation (``setpoint_m`` and scenario events) and the node graph all call it.

Defaults: the simulated sonar measures ``[0.1, 50] m`` (``SonarParams`` and
``config/plant_sim.yaml`` ``min_range``/``max_range``). The stand-off interval keeps a margin
inside it: ``min_standoff = 0.1 + 0.9 = 1.0 m`` (0.9 m covers the 0.64 m overshoot of the
shipped ``paper_step`` plus the +-0.15 m sonar noise) and ``max_standoff = 50 - 5 = 45 m``
(10 % of the maximum range).

The rate limit (:func:`reference_step`) moves the commanded position toward the setpoint at no
more than ``setpoint_rate_limit`` [m/s] with the matching commanded speed, so a large step
becomes a ramp (the paper: "position and velocity commands consistent with a stepwise
acceleration profile can be used to control the overshoot"). ``0`` turns it off: the setpoint
is applied as a step, bit for bit as before.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from auv_msgs_util.errors import UserError
from auv_sonar_servo.batch_ops import maximum, minimum, where

#: Measurable interval of the simulated sonar [m] (``SonarParams`` defaults).
SONAR_MIN_RANGE_M = 0.1
SONAR_MAX_RANGE_M = 50.0
#: Margins kept inside the sonar's interval [m].
MIN_STANDOFF_MARGIN_M = 0.9
MAX_STANDOFF_MARGIN_M = 5.0
DEFAULT_MIN_STANDOFF = SONAR_MIN_RANGE_M + MIN_STANDOFF_MARGIN_M
DEFAULT_MAX_STANDOFF = SONAR_MAX_RANGE_M - MAX_STANDOFF_MARGIN_M
#: ``frame_id`` of the target-fixed frame (the range estimator's default ``frame_id``).
TARGET_FRAME = 'sonar_target'


def check_setpoint(x_com: Any, min_standoff: ArrayLike, max_standoff: ArrayLike,
                   name: str = 'setpoint') -> float:
    """Return ``x_com`` [m] as float if it is a safe stand-off, else raise a one-line ValueError.

    Parameters
    ----------
    x_com : float
        Commanded position in the target frame [m].
    min_standoff, max_standoff : array_like
        Allowed stand-off distances [m]; ``x_com`` must lie in ``[-max_standoff,
        -min_standoff]`` (for every element of a batch).
    name : str
        Field named in the message.
    """
    lo = float(np.max(-np.asarray(max_standoff, dtype=float)))
    hi = float(np.min(-np.asarray(min_standoff, dtype=float)))
    allowed = (f'must be in [{lo:g}, {hi:g}] m (target frame: between max_standoff and '
               'min_standoff in front of the target)')
    try:
        x = float(x_com)
    except (TypeError, ValueError):
        x = math.nan
        shown = repr(x_com)
    else:
        shown = f'{x:g}'
    if isinstance(x_com, bool) or not math.isfinite(x):
        why = 'not a finite number'
    elif x >= 0.0:
        why = 'the target is at 0, positive is behind it: the vehicle would hit the target'
    elif x > hi:
        why = 'closer than min_standoff (sonar minimum range plus a margin for overshoot)'
    elif x < lo:
        why = 'farther than max_standoff (sonar maximum range minus a margin)'
    else:
        return x
    raise UserError(f'{name} = {shown} is not allowed: {allowed}; {why}')


def check_standoff_interval(min_standoff: float, max_standoff: float) -> None:
    """Raise a one-line ValueError unless ``0 < min_standoff < max_standoff`` [m] (elementwise)."""
    lo, hi = np.asarray(min_standoff, dtype=float), np.asarray(max_standoff, dtype=float)
    if np.any(~(hi > lo)):
        raise UserError(f'max_standoff = {np.max(hi) if hi.ndim else float(hi):g} is not '
                         f'allowed: must be > min_standoff = '
                         f'{np.min(lo) if lo.ndim else float(lo):g} (m)')


def check_setpoint_frame(frame_id: str, target_frame: str = TARGET_FRAME) -> str:
    """Return ``frame_id`` if a setpoint in it can be read as a target-frame position.

    Empty means the target frame. Any other frame is refused: there is no TF in this project,
    so e.g. an ``odom`` position would silently be misread as a stand-off.
    """
    if frame_id not in ('', target_frame):
        raise UserError(f'frame_id = {frame_id!r} is not allowed: must be empty or '
                         f'{target_frame!r} (setpoints are positions in the target frame; '
                         'there is no TF to convert others)')
    return frame_id


def reference_step(x_ref: Any, setpoint: Any, rate_limit: Any, dt: float) -> tuple[Any, Any]:
    """Advance the rate-limited commanded position by ``dt`` [s]: THE rule, one text on
    Python floats (a node), on arrays (a batch; the :mod:`~auv_sonar_servo.batch_ops` names)
    and compiled per vehicle (:mod:`auv_plant_sim.sim.compiled`).

    Parameters
    ----------
    x_ref : float or array
        Commanded position so far [m].
    setpoint : float or array
        Where the command is going [m].
    rate_limit : float or array
        Largest commanded speed [m/s]; ``0`` jumps to the setpoint (no limit).
    dt : float
        Step [s].

    Returns
    -------
    x_ref_new, xdot_ref : float or array
        New commanded position [m] and the commanded speed that reaches it [m/s] (0 where the
        limit is off or the setpoint is reached).
    """
    reach = rate_limit * dt
    gap = setpoint - x_ref
    step = minimum(maximum(gap, -reach), reach)
    limited = (rate_limit > 0.0) & (abs(gap) > reach)
    x_new = where(limited, x_ref + step, setpoint)
    # the sign of the step times the limit (0 for a zero step: dt = 0)
    xdot = where(limited, where(step > 0.0, rate_limit, where(step < 0.0, -rate_limit, 0.0)),
                 0.0)
    return x_new, xdot
