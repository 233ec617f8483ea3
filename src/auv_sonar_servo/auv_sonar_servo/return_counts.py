"""The estimator's counts, defined once (pure, no rclpy): from the per-return statuses.

The ``range_estimator`` node steps :class:`~auv_sonar_servo.estimator_pipeline.EstimatorPipeline`
once per sonar return it takes in (while active) and publishes that return's status on
:data:`RETURN_STATUS_TOPIC` (sensor_msgs/JointState, stamp = the return's stamp, names
:data:`STATUS_FIELDS`, values in ``position``: the status code, 1.0 if the estimate was
published for it, and the return's normalised innovation squared, NaN where the filter made no
innovation). ``auv-servo run`` counts the statuses its node emitted, ``auv-servo
analyze`` the statuses recorded in the bag and ``auv-servo reestimate`` the statuses of its own
run over the recorded returns, each with :func:`count_returns`, so the same statuses give the
same numbers under the same names (:data:`COUNT_NAMES`):

``returns``
    returns the estimator took in (one status each);
``accepted``
    returns the filter took: passed the gate, or (re-)initialised the filter
    (``initialized``, a part of ``accepted``: its first return, or the first after a gap
    longer than ``coast_timeout_s``);
``reacquired``
    returns the filter re-acquired on after ``reacquire_count`` rejections in a row;
``rejected``, ``invalid``, ``uninitialized``
    outside the gate; REP-117 no-return codes or outside the valid interval; valid but no
    filter to take it;
``foreign``, ``out_of_order``, ``flood``
    dropped by screening before the filter (wrong frame / radiation type; stamp not after
    the last used one; closer than ``1 / max_rate_hz`` to it);
``published``
    returns for which the estimate was published (not while confirming or coasting too long).

Every return has exactly one status: ``returns`` = accepted + reacquired + rejected + invalid
+ uninitialized + foreign + out_of_order + flood.
"""

from __future__ import annotations

from typing import Any, Iterable

import numpy as np

from auv_sonar_servo.estimator_pipeline import (ACCEPTED, FLOOD, FOREIGN, INITIALIZED, INVALID,
                                                OUT_OF_ORDER, REACQUIRED, REJECTED,
                                                UNINITIALIZED)

__all__ = ['RETURN_STATUS_TOPIC', 'STATUS_FIELDS', 'COUNT_NAMES', 'STATUS_NAMES',
           'count_returns', 'counts_from_histogram', 'describe_counts', 'ReturnTally',
           'WithheldRun', 'withheld_why']

RETURN_STATUS_TOPIC = 'range_estimator/return_status'
"""Relative topic of the estimator's per-return status (in the vehicle's namespace)."""
STATUS_FIELDS = ('status', 'published', 'nis')
"""JointState ``name`` of a per-return status; the values are in ``position``."""
COUNT_NAMES = ('returns', 'accepted', 'initialized', 'reacquired', 'rejected', 'invalid',
               'uninitialized', 'foreign', 'out_of_order', 'flood', 'published')
"""The names of the counts, in report order (see module docstring)."""
STATUS_NAMES = {ACCEPTED: 'accepted', REJECTED: 'rejected', INVALID: 'invalid',
                REACQUIRED: 'reacquired', INITIALIZED: 'initialized',
                UNINITIALIZED: 'uninitialized', FOREIGN: 'foreign',
                OUT_OF_ORDER: 'out_of_order', FLOOD: 'flood'}
"""Status code -> name of the count it adds to (``initialized`` also adds to ``accepted``)."""
_N_STATUS = max(STATUS_NAMES) + 1


def counts_from_histogram(histogram: Any, published: int) -> dict[str, int]:
    """The counts of :data:`COUNT_NAMES` from the number of returns per status code
    (``histogram[code]``) and the number of returns the estimate was published for."""
    h = [int(v) for v in histogram] + [0] * max(0, _N_STATUS - len(histogram))
    out = {'returns': sum(h)}
    out.update({name: h[code] for code, name in sorted(STATUS_NAMES.items())})
    out['accepted'] = h[ACCEPTED] + h[INITIALIZED]
    out['published'] = int(published)
    return {k: out[k] for k in COUNT_NAMES}


def count_returns(statuses: Iterable[Any], published: Iterable[Any] | None = None
                  ) -> dict[str, int]:
    """The counts of :data:`COUNT_NAMES` of a sequence of per-return statuses.

    Parameters
    ----------
    statuses : iterable of int
        One status code per return (a key of :data:`STATUS_NAMES`; floats holding an integer,
        as the JointState ``position`` carries them, are accepted).
    published : iterable of bool, optional
        Per return, whether the estimate was published for it (same length); none: 0.

    Raises
    ------
    ValueError
        A code that is not a status, or ``published`` of another length.
    """
    codes = np.asarray(list(statuses), dtype=float).reshape(-1)
    known = np.isin(codes, list(STATUS_NAMES))
    if not np.all(known):
        raise ValueError(f'not an estimator status: {codes[~known][0]:g} (known: '
                         f'{sorted(STATUS_NAMES)})')
    n_published = 0
    if published is not None:
        flags = np.asarray(list(published), dtype=float).reshape(-1)
        if flags.size != codes.size:
            raise ValueError(f'{flags.size} published flags for {codes.size} statuses')
        n_published = int(np.count_nonzero(flags))
    return counts_from_histogram(np.bincount(codes.astype(np.int64), minlength=_N_STATUS),
                                 n_published)


def describe_counts(counts: dict[str, Any], what: str = 'returns') -> str:
    """``'A/R/I of N <what>; re-acquired .., published ..'`` (accepted / rejected / invalid,
    the screened and uninitialised ones where there are any): the line every tool prints."""
    rest = [f'{k.replace("_", " ")} {counts[k]}'
            for k in ('uninitialized', 'foreign', 'out_of_order', 'flood') if counts.get(k)]
    return (f"{counts['accepted']}/{counts['rejected']}/{counts['invalid']} of "
            f"{counts['returns']} {what}; " + ', '.join(
                [f"re-acquired {counts['reacquired']}"] + rest
                + [f"published {counts['published']}"]))


class ReturnTally:
    """Running counts of the statuses one estimator emitted (what the node keeps, in O(1))."""

    def __init__(self) -> None:
        self.histogram = [0] * _N_STATUS
        self.published = 0

    def add(self, status: Any, published: Any) -> None:
        """One return's status (a key of :data:`STATUS_NAMES`) and whether it was published."""
        self.histogram[int(status)] += 1
        self.published += bool(published)

    def counts(self) -> dict[str, int]:
        """:func:`counts_from_histogram` of the statuses added so far."""
        return counts_from_histogram(self.histogram, self.published)


#: Why the estimator publishes nothing, by the status of its unpublished returns in a row.
_WHY = {INVALID: 'invalid (no target within the sonar\'s range, or outside its valid '
                 'interval)',
        REJECTED: 'outside the innovation gate',
        UNINITIALIZED: 'taken in with no filter to take them',
        FOREIGN: 'from a foreign frame or radiation type',
        OUT_OF_ORDER: 'out of order', FLOOD: 'too close together (flood)'}


class WithheldRun:
    """The estimator's unpublished returns in a row, from its per-return statuses (what a
    consumer of :data:`RETURN_STATUS_TOPIC` keeps to say why no estimate comes)."""

    def __init__(self) -> None:
        self.run = 0                     # unpublished returns since the last published one
        self.status: int | None = None   # the last one's status code
        self.received_ns: int | None = None

    def add(self, status: Any, published: Any, received_ns: int) -> None:
        """One status message: its code, its published flag and when it arrived [ns]."""
        self.run = 0 if bool(published) else self.run + 1
        self.status = int(status)
        self.received_ns = int(received_ns)


def withheld_why(run: WithheldRun, now_ns: int, silent_s: float) -> str:
    """Why the estimator publishes no estimate, in words ('' when its statuses say nothing:
    none received, or its last return was published).

    Parameters
    ----------
    run : WithheldRun
        The statuses received so far.
    now_ns : int
        Now [ns] on the receiver's clock.
    silent_s : float
        A status older than this [s] means the estimator takes in no return (sonar silent, or
        the estimator inactive).
    """
    if run.received_ns is None or run.status is None:
        return ''
    age = (now_ns - run.received_ns) * 1e-9
    if age > silent_s:
        return (f'the estimator took in no sonar return for {age:.2f} s (sonar silent, or '
                'the estimator inactive)')
    if run.run == 0:
        return ''
    n = f'its last {run.run} returns were' if run.run > 1 else 'its last return was'
    if run.status in (INITIALIZED, ACCEPTED, REACQUIRED):
        return (f'the estimator is confirming a fresh filter ({n} taken, not yet '
                'published)')
    return f'the estimator withholds it: {n} {_WHY.get(run.status, STATUS_NAMES[run.status])}'
