"""Time series of ``auv-servo analyze`` decoded from a recorded rosbag2 MCAP bag.

Reads a bag with a fast, validating MCAP scanner (chunk and data-section CRCs, record bounds,
statistics and ``rosbag2`` metadata counts: a truncated, bit-flipped or non-MCAP input raises
:class:`~auv_msgs_util.rosbag2_mcap.BagError`) and decodes only the fields it needs straight from
the CDR bytes (``sensor_msgs/Range``, ``nav_msgs/Odometry``, ``sensor_msgs/JointState``:
command, controller state and the online thruster-lag estimate,
``geometry_msgs/PointStamped``, the ``force.x`` of ``geometry_msgs/WrenchStamped``
``thruster/thrust``); ``/diagnostics`` (a few Hz) goes through
``rclpy.serialization.deserialize_message``. The estimator's counts are those of the
per-return statuses in the bag (``range_estimator/return_status``, counted by
:func:`auv_sonar_servo.return_counts.count_returns`, as ``auv-servo run`` and ``reestimate``
count them); a bag recorded without that topic falls back to the estimator's cumulative
``/diagnostics`` counters (:func:`counts_over_bag`, a ``source`` saying so).

Vehicles: each vehicle topic is matched by its relative name in any namespace
(:mod:`auv_msgs_util.namespaces`), so a bag of ``auv-servo run --vehicles N`` gives one series
per vehicle (``/auv1``, ...; its ``/diagnostics`` statuses by their ``auv1/...`` names).
"""

from __future__ import annotations

import math
import os
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from auv_msgs_util.errors import UserError
from auv_plant_sim.metrics.step import setpoint_changes
from auv_msgs_util.namespaces import diagnostic_name, normalize_namespace
from auv_sonar_servo.topics import namespaces_in, split_topic
from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import ChannelRef, resolve_bag, scan_bag
from auv_msgs_util.cdr import (CdrError, decode_joint_state, decode_odometry,
                               decode_point_stamped_x, decode_range_variance)
from auv_sonar_servo.lag_estimator import ESTIMATE_NAMES
from auv_sonar_servo.return_counts import (COUNT_NAMES, RETURN_STATUS_TOPIC, STATUS_FIELDS,
                                           count_returns)

__all__ = ['AnalysisError', 'BagSeries', 'COUNT_KEYS', 'PROGRESS_THRESHOLD', 'load_series',
           'load_fleet', 'counts_over_bag', 'return_status_counts', 'setpoint_history',
           'as_float', 'as_int', 'STATUS_NIS_FIELD']

PROGRESS_THRESHOLD = 100_000


class AnalysisError(UserError):
    """Bad input to the analysis (one-line message; ``auv-servo`` prints it, exit 2)."""


def _bag_files(path: Path) -> tuple[list[Path], int | None]:
    _, files, info = resolve_bag(path)
    if info is None:
        return files, None
    try:
        return files, int(info.get('message_count', 0))
    except (TypeError, ValueError) as exc:
        raise BagError(f'{path / "metadata.yaml"} is not valid rosbag2 metadata: '
                       f'message_count {exc}') from None


@dataclass
class BagSeries:
    """Time series decoded from one bag (times in s, header stamps)."""

    name: str
    range_t: np.ndarray
    range_z: np.ndarray
    range_var: np.ndarray
    truth_t: np.ndarray
    truth_x: np.ndarray
    truth_v: np.ndarray
    est_t: np.ndarray
    est_x: np.ndarray
    est_v: np.ndarray
    est_var: np.ndarray
    est_var_v: np.ndarray
    cmd_t: np.ndarray
    cmd: np.ndarray
    state_t: np.ndarray
    state: dict[str, np.ndarray]
    diag_t: np.ndarray
    nis: np.ndarray
    gate: np.ndarray
    estimator_last: dict[str, str]
    estimator_counts: dict[str, Any]
    controller_t: np.ndarray
    controller_level: np.ndarray
    controller_last: dict[str, str]
    setpoint_topic: float | None
    message_count: int
    namespace: str = '/'
    #: ``/controller/lag_estimate``: stamps [s], the online thruster-lag estimate [s] and its
    #: log spread (empty when the lag was not estimated online)
    lag_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lag_tau: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lag_spread: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the controller's setpoint history, ``(t_start [s], setpoint [m, target frame])`` per
    #: change (:func:`setpoint_history`), and where it came from
    setpoint_history: list[tuple[float, float]] = field(default_factory=list)
    setpoint_history_source: str = 'none'
    #: ``thruster/thrust``: stamps [s] and the plant's actual (lagged) surge thrust [N]
    thrust_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    thrust_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: ``range_estimator/return_status``: the stamp [s] of every return the estimator took in
    #: and its NIS (NaN where the status carries none: a ``nis`` field is optional)
    status_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    status_nis: np.ndarray = field(default_factory=lambda: np.zeros(0))


class _Collector:
    def __init__(self) -> None:
        self.range: list[tuple] = []
        self.truth: list[tuple] = []
        self.est: list[tuple] = []
        self.cmd: list[tuple] = []
        self.state_t: list[float] = []
        self.state_names: list[str] | None = None
        self.state_rows: list[list[float]] = []
        self.diag: list[bytes] = []
        self.setpoint: list[tuple] = []
        self.lag: list[tuple] = []
        self.status: list[tuple] | None = None   # per-return statuses (None: no such topic)
        self.status_nis: list[tuple] = []        # (stamp, NIS) per return status
        self.thrust: list[tuple] = []
        self.problems: list[str] = []

    def on_channel(self, ch: ChannelRef, rel: str) -> Any:
        """Handler of a channel whose topic is the vehicle topic ``rel`` (relative name)."""
        t = ch.type_name
        topic = ch.topic
        if rel == 'sonar/range' and t == 'sensor_msgs/msg/Range':
            return self._wrap(self.range.append, decode_range_variance, topic)
        if t == 'nav_msgs/msg/Odometry' and rel in ('truth/odom', 'range_estimate'):
            out = self.truth if rel == 'truth/odom' else self.est
            return self._wrap(out.append, decode_odometry, topic)
        if rel == 'thruster/command' and t == 'sensor_msgs/msg/JointState':
            return self._wrap(self.cmd.append, _command, topic)
        if rel == 'controller/state' and t == 'sensor_msgs/msg/JointState':
            return self._state
        if rel == 'setpoint' and t == 'geometry_msgs/msg/PointStamped':
            return self._wrap(self.setpoint.append, decode_point_stamped_x, topic)
        if rel == 'controller/lag_estimate' and t == 'sensor_msgs/msg/JointState':
            return self._wrap(self.lag.append, _lag_estimate, topic)
        if rel == RETURN_STATUS_TOPIC and t == 'sensor_msgs/msg/JointState':
            self.status = self.status if self.status is not None else []
            return self._wrap(self._on_status, _return_status, topic)
        if rel == 'thruster/thrust' and t == 'geometry_msgs/msg/WrenchStamped':
            # Wrench starts with force (a Vector3) as PointStamped with its point: force.x
            return self._wrap(self.thrust.append, decode_point_stamped_x, topic)
        return None

    def has_data(self) -> bool:
        """A vehicle's sonar, truth or estimate was recorded."""
        return bool(self.range or self.truth or self.est)


    def _on_status(self, row: tuple[float, float, float, float]) -> None:
        assert self.status is not None
        self.status.append(row[:2])
        self.status_nis.append(row[2:])

    def _wrap(self, append: Any, decode: Any, topic: str) -> Any:
        def handler(data: Any, _log_t: int) -> None:
            try:
                append(decode(data))
            except (struct.error, CdrError, IndexError):
                raise AnalysisError(f'{topic}: message does not decode as its type') from None
        return handler

    def _state(self, data: Any, _log_t: int) -> None:
        try:
            t, names, pos, _vel = decode_joint_state(data)
        except (struct.error, CdrError, IndexError, UnicodeDecodeError):
            raise AnalysisError('/controller/state: message does not decode') from None
        if self.state_names is None:
            self.state_names = names
        if names != self.state_names or len(pos) != len(names):
            idx = {n: i for i, n in enumerate(names)}
            pos = [pos[idx[n]] if n in idx and idx[n] < len(pos) else math.nan
                   for n in self.state_names]
        self.state_t.append(t)
        self.state_rows.append(pos)


class _FleetCollector:
    """Dispatches each vehicle topic to the collector of its namespace
    (:mod:`auv_msgs_util.namespaces`); ``/diagnostics`` is shared."""

    def __init__(self) -> None:
        self.by_ns: dict[str, _Collector] = {}
        self.diag: list[bytes] = []

    def on_channel(self, ch: ChannelRef) -> Any:
        if ch.topic == '/diagnostics' and ch.type_name == 'diagnostic_msgs/msg/DiagnosticArray':
            return lambda data, _t: self.diag.append(bytes(data))
        split = split_topic(ch.topic)
        if split is None:
            return None
        ns, rel = split
        return self.by_ns.setdefault(ns, _Collector()).on_channel(ch, rel)

    def namespaces(self) -> list[str]:
        """The namespaces with vehicle data, sorted (``/`` first, ``/auv2`` before ``/auv10``)."""
        have = [ns for ns, c in self.by_ns.items() if c.has_data()]
        return namespaces_in([f'{ns.rstrip("/")}/sonar/range' for ns in have])

def _command(data: Any) -> tuple[float, float]:
    t, _names, _pos, vel = decode_joint_state(data)
    return t, (vel[0] if vel else math.nan)


def _lag_estimate(data: Any) -> tuple[float, float, float]:
    t, names, pos, _vel = decode_joint_state(data)
    values = dict(zip(names, pos))
    tau, spread = ESTIMATE_NAMES
    return t, values.get(tau, math.nan), values.get(spread, math.nan)


#: The name of a per-return status's NIS (``position`` value; a bag recorded before it was
#: published has none: NaN).
STATUS_NIS_FIELD = STATUS_FIELDS[2]


def _return_status(data: Any) -> tuple[float, float, float, float]:
    t, names, pos, _vel = decode_joint_state(data)
    values = dict(zip(names, pos))
    status, published = STATUS_FIELDS[:2]
    return (values.get(status, math.nan), values.get(published, math.nan), t,
            values.get(STATUS_NIS_FIELD, math.nan))


def return_status_counts(statuses: list[tuple] | None, diags: list[dict[str, str]],
                         diag_t: list[float], range_t: np.ndarray) -> dict[str, Any]:
    """The estimator's counts of a bag: :func:`~auv_sonar_servo.return_counts.count_returns`
    of its recorded per-return statuses (``(status, published)`` each; ``source``
    ``'range_estimator/return_status'``), or without that topic the ``/diagnostics`` fallback
    of :func:`counts_over_bag` (``returns`` and ``published`` None: not known there)."""
    if statuses is not None:
        try:
            counts: dict[str, Any] = count_returns([s for s, _ in statuses],
                                                   [p for _, p in statuses])
        except ValueError as exc:
            raise AnalysisError(f'{RETURN_STATUS_TOPIC}: {exc}') from None
        return {**counts, 'source': RETURN_STATUS_TOPIC}
    old = counts_over_bag(diags, diag_t, range_t)
    return {**dict.fromkeys(COUNT_NAMES), **old}


def _cols(rows: list[tuple], k: int) -> list[np.ndarray]:
    if not rows:
        return [np.zeros(0) for _ in range(k)]
    a = np.asarray(rows, dtype=float)
    return [a[:, i] for i in range(k)]


def _sorted(t: np.ndarray, *cols: np.ndarray) -> list[np.ndarray]:
    if t.size and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        return [t[order]] + [c[order] for c in cols]
    return [t, *cols]


def load_series(path: str | os.PathLike[str], *, progress: bool | None = None,
                namespace: str | None = None) -> BagSeries:
    """Decode the analysis topics of one vehicle of a bag (see module docstring).

    ``namespace`` (``/auv1``; default: ``/`` if the bag has un-namespaced vehicle topics, else
    the first vehicle namespace) selects the vehicle.

    Raises
    ------
    BagError
        Unreadable, truncated or corrupted bag.
    AnalysisError
        A message does not decode as its declared type, or no such namespace.
    """
    fleet = load_fleet(path, progress=progress)
    if namespace is None:
        return next(iter(fleet.values()))
    ns = normalize_namespace(namespace)
    if ns not in fleet:
        raise AnalysisError(f'--namespace {namespace}: {Path(path).name} has no vehicle topics '
                            f'in {ns} (it holds: {", ".join(fleet)})')
    return fleet[ns]


def load_fleet(path: str | os.PathLike[str], *,
               progress: bool | None = None) -> dict[str, BagSeries]:
    """Decode every vehicle of a bag in one pass: namespace (``/``, ``/auv1``, ...) to its
    series, in namespace order (a bag without vehicle data gives one empty ``/`` entry)."""
    p = Path(path)
    files, meta_count = _bag_files(p)
    fleet = _FleetCollector()
    bar = None
    if progress is None:
        size = sum(f.stat().st_size for f in files)
        est = meta_count if meta_count is not None else size // 100
        progress = est > PROGRESS_THRESHOLD
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(f.stat().st_size for f in files), unit='B', unit_scale=True,
                   desc=f'reading {p.name}', file=sys.stderr, leave=False)
    try:
        n = scan_bag(p, fleet.on_channel, progress=bar.update if bar else None)
    finally:
        if bar is not None:
            bar.close()
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message
    diags = []
    for data in fleet.diag:
        try:
            diags.append(deserialize_message(data, DiagnosticArray))
        except Exception:
            raise AnalysisError('/diagnostics: message does not decode') from None
    namespaces = fleet.namespaces() or ['/']
    multi = len(namespaces) > 1
    return {ns: _series(p, fleet.by_ns.get(ns) or _Collector(), diags, ns, n, multi)
            for ns in namespaces}


def _series(p: Path, col: _Collector, diags: list[Any], ns: str, n: int,
            multi: bool) -> BagSeries:
    est_name = diagnostic_name(ns, 'range_estimator')
    ctl_name = diagnostic_name(ns, 'sliding_mode_controller')
    diag_t, nis, gate, ctl_t, ctl_level = [], [], [], [], []
    est_counts: list[dict[str, str]] = []
    est_last: dict[str, str] = {}
    ctl_last: dict[str, str] = {}
    ctl_sp: list[float] = []
    for msg in diags:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == est_name:
                est_last = values
                est_counts.append(values)
                diag_t.append(t)
                nis.append(as_float(values.get('nis')))
                gate.append(as_float(values.get('gate_threshold')))
            elif s.name == ctl_name:
                ctl_last = values
                ctl_sp.append(as_float(values.get('setpoint_m')))
                ctl_t.append(t)
                ctl_level.append(s.level[0] if isinstance(s.level, bytes) else int(s.level))
    rt, rz, rvar = _cols(col.range, 3)
    tt, tx, tv, _, _ = _cols(col.truth, 5)
    et, ex, ev, evar, evarv = _cols(col.est, 5)
    ct, cv = _cols(col.cmd, 2)
    rt, rz, rvar = _sorted(rt, rz, rvar)
    tt, tx, tv = _sorted(tt, tx, tv)
    et, ex, ev, evar, evarv = _sorted(et, ex, ev, evar, evarv)
    ct, cv = _sorted(ct, cv)
    lt, ltau, lspread = _sorted(*_cols(col.lag, 3))
    tht, thf = _sorted(*_cols(col.thrust, 2))
    rst, rsnis = _sorted(*_cols(col.status_nis, 2))
    st_t = np.asarray(col.state_t, dtype=float)
    rows = (np.asarray(col.state_rows, dtype=float) if col.state_rows
            else np.zeros((0, len(col.state_names or []))))
    order = np.argsort(st_t, kind='stable')
    state = {name: rows[order, i] for i, name in enumerate(col.state_names or [])}
    ctl_order = np.argsort(np.asarray(ctl_t, dtype=float), kind='stable')
    history, history_src = setpoint_history(
        st_t[order], state.get('setpoint'), np.asarray(ctl_t, dtype=float)[ctl_order],
        np.asarray(ctl_sp, dtype=float)[ctl_order], col.setpoint)
    return BagSeries(
        name=f'{p.name} {ns}' if multi else p.name, namespace=ns,
        range_t=rt, range_z=rz, range_var=rvar, truth_t=tt, truth_x=tx, truth_v=tv,
        est_t=et, est_x=ex, est_v=ev, est_var=evar, est_var_v=evarv, cmd_t=ct, cmd=cv,
        state_t=st_t[order], state=state, diag_t=np.asarray(diag_t), nis=np.asarray(nis),
        gate=np.asarray(gate), estimator_last=est_last, controller_t=np.asarray(ctl_t),
        controller_level=np.asarray(ctl_level, dtype=int), controller_last=ctl_last,
        estimator_counts=return_status_counts(col.status, est_counts, diag_t, rt),
        setpoint_topic=col.setpoint[-1][1] if col.setpoint else None, message_count=n,
        lag_t=lt, lag_tau=ltau, lag_spread=lspread, setpoint_history=history,
        setpoint_history_source=history_src, thrust_t=tht, thrust_n=thf, status_t=rst,
        status_nis=rsnis)


def setpoint_history(state_t: np.ndarray, state_setpoint: np.ndarray | None,
                     diag_t: np.ndarray, diag_setpoint: np.ndarray,
                     topic: list[tuple]) -> tuple[list[tuple[float, float]], str]:
    """The controller's setpoint history in a bag and its source, the most exact one first.

    ``/controller/state`` ``setpoint`` (the setpoint each control cycle used, at the stamp of
    the estimate it used: ``ros2 param set``, ``/setpoint`` and scenario events alike), else
    the controller's ``/diagnostics`` ``setpoint_m`` (a change is placed at the first status
    holding it, up to one diagnostics period late), else the ``/setpoint`` messages (stamps;
    refused ones included). Each a list of ``(t_start [s], setpoint [m])`` per change
    (:func:`~auv_plant_sim.metrics.step.setpoint_changes`); empty with source ``'none'``.
    """
    if state_setpoint is not None:
        changes = setpoint_changes(state_t, state_setpoint)
        if changes:
            return changes, '/controller/state'
    changes = setpoint_changes(diag_t, diag_setpoint)
    if changes:
        return changes, 'controller diagnostics'
    if topic:
        t, x = _sorted(*_cols(topic, 2))
        changes = setpoint_changes(t, x)
        if changes:
            return changes, '/setpoint'
    return [], 'none'


COUNT_KEYS = ('accepted', 'rejected', 'invalid', 'reacquired')


def counts_over_bag(diags: list[dict[str, str]], diag_t: list[float],
                     range_t: np.ndarray) -> dict[str, Any]:
    """The estimator's counts for the returns in the bag, from its cumulative /diagnostics.

    The node's counters run from its start, not the bag's. When the first recorded status
    counts no more returns than the bag holds up to its stamp, the node started inside the bag
    and the last values are the bag's counts (``source`` ``'diagnostics (node started in the
    bag)'``). Otherwise the counts are the counters' increases from the first recorded status
    on (``'diagnostics increase from t = ... s'``; returns before it are not attributed).
    A counter that goes down (a restarted node) adds its new value.
    """
    pairs = [(t, {k: as_int(d.get(k)) for k in COUNT_KEYS}) for t, d in zip(diag_t, diags)]
    pairs = sorted(((t, r) for t, r in pairs if None not in r.values()), key=lambda p: p[0])
    if not pairs:
        return {**{k: None for k in COUNT_KEYS}, 'source': 'no estimator /diagnostics'}
    t_first, first = pairs[0]
    rows = [r for _, r in pairs]
    seen = int(np.sum(range_t <= t_first + 1e-9))
    counted = first['accepted'] + first['rejected'] + first['invalid']
    started_inside = counted <= seen
    out: dict[str, Any] = {}
    for k in COUNT_KEYS:
        total = first[k] if started_inside else 0
        for prev, cur in zip(rows, rows[1:]):
            total += cur[k] - prev[k] if cur[k] >= prev[k] else cur[k]
        out[k] = int(total)
    out['source'] = ('diagnostics (node started in the bag)' if started_inside
                     else f'diagnostics increase from t = {t_first:.2f} s')
    return out


def as_float(v: Any) -> float:
    """A diagnostics value as a float, NaN when missing or not a number."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def as_int(v: Any) -> int | None:
    """A diagnostics value as an int, None when missing or not an integer."""
    try:
        return int(v)
    except (TypeError, ValueError):
        return None
