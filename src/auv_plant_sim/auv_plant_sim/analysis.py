"""``auv-servo analyze``: metrics and plots from recorded rosbag2 MCAP bags.

Reads a bag with a fast, validating MCAP scanner (chunk and data-section CRCs, record bounds,
statistics and ``rosbag2`` metadata counts: a truncated, bit-flipped or non-MCAP input raises
:class:`~auv_msgs_util.rosbag2_mcap.BagError`) and decodes only the fields it needs straight from
the CDR bytes (``sensor_msgs/Range``, ``nav_msgs/Odometry``, ``sensor_msgs/JointState``,
``geometry_msgs/PointStamped``); ``/diagnostics`` (a few Hz) goes through
``rclpy.serialization.deserialize_message``.

Metrics (``DIR/metrics.json``, one entry per bag): settling time (in the band of
:func:`~auv_msgs_util.metrics.settling_band`, its noise floor from the ``/sonar/range``
variance), overshoot, steady-state error, IAE, propeller chatter, estimator error against
truth, the sonar returns accepted / rejected / invalid within the bag (from the estimator's
cumulative ``/diagnostics`` counters, see ``_counts_over_bag``), failsafe time.
Plots (``DIR/*.png``): position and setpoint, propeller speed,
sliding-surface terms (the paper's Fig. 4), estimate vs truth with a +-2 sigma band, NIS with
its gate. ``--compare`` overlays further bags.

Vehicles: each vehicle topic is matched by its relative name in any namespace
(:mod:`auv_msgs_util.namespaces`), so a bag of ``auv-servo run --vehicles N`` gives one section
per vehicle (``/auv1``, ...; its ``/diagnostics`` statuses by their ``auv1/...`` names), and
``--namespace`` selects one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from auv_msgs_util.errors import UserError
from auv_msgs_util.metrics import format_settling, step_response_metrics
from auv_msgs_util.namespaces import (diagnostic_name, namespaces_in, normalize_namespace,
                                      split_topic)
from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_reader import ChannelRef, resolve_bag, scan_bag
from auv_msgs_util.cdr import (CdrError, decode_joint_state, decode_odometry,
                               decode_point_stamped_x, decode_range, decode_range_return,
                               decode_range_variance)

__all__ = ['AnalysisError', 'BagSeries', 'analyze_bag', 'load_series', 'load_fleet',
           'add_arguments', 'run',
           'decode_range', 'decode_range_return', 'decode_odometry', 'decode_joint_state']

PROGRESS_THRESHOLD = 100_000
LATE_WINDOW_S = 10.0


class AnalysisError(UserError):
    """Bad input to the analysis (one-line message; ``auv-servo`` prints it, exit 2)."""


# --------------------------------------------------------------------------------------
# Bag files (the validating scan is auv_msgs_util.bag_reader.scan_bag)
# --------------------------------------------------------------------------------------
def _bag_files(path: Path) -> tuple[list[Path], int | None]:
    _, files, info = resolve_bag(path)
    if info is None:
        return files, None
    try:
        return files, int(info.get('message_count', 0))
    except (TypeError, ValueError) as exc:
        raise BagError(f'{path / "metadata.yaml"} is not valid rosbag2 metadata: '
                       f'message_count {exc}') from None


# --------------------------------------------------------------------------------------
# Series extraction
# --------------------------------------------------------------------------------------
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
        return None

    def has_data(self) -> bool:
        """A vehicle's sonar, truth or estimate was recorded."""
        return bool(self.range or self.truth or self.est)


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
    for msg in diags:
        t = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for s in msg.status:
            values = {kv.key: kv.value for kv in s.values}
            if s.name == est_name:
                est_last = values
                est_counts.append(values)
                diag_t.append(t)
                nis.append(_float(values.get('nis')))
                gate.append(_float(values.get('gate_threshold')))
            elif s.name == ctl_name:
                ctl_last = values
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
    st_t = np.asarray(col.state_t, dtype=float)
    rows = (np.asarray(col.state_rows, dtype=float) if col.state_rows
            else np.zeros((0, len(col.state_names or []))))
    order = np.argsort(st_t, kind='stable')
    state = {name: rows[order, i] for i, name in enumerate(col.state_names or [])}
    return BagSeries(
        name=f'{p.name} {ns}' if multi else p.name, namespace=ns,
        range_t=rt, range_z=rz, range_var=rvar, truth_t=tt, truth_x=tx, truth_v=tv,
        est_t=et, est_x=ex, est_v=ev, est_var=evar, est_var_v=evarv, cmd_t=ct, cmd=cv,
        state_t=st_t[order], state=state, diag_t=np.asarray(diag_t), nis=np.asarray(nis),
        gate=np.asarray(gate), estimator_last=est_last, controller_t=np.asarray(ctl_t),
        controller_level=np.asarray(ctl_level, dtype=int), controller_last=ctl_last,
        estimator_counts=_counts_over_bag(est_counts, diag_t, rt),
        setpoint_topic=col.setpoint[-1][1] if col.setpoint else None, message_count=n)


COUNT_KEYS = ('accepted', 'rejected', 'invalid', 'reacquired')


def _counts_over_bag(diags: list[dict[str, str]], diag_t: list[float],
                     range_t: np.ndarray) -> dict[str, Any]:
    """The estimator's counts for the returns in the bag, from its cumulative /diagnostics.

    The node's counters run from its start, not the bag's. When the first recorded status
    counts no more returns than the bag holds up to its stamp, the node started inside the bag
    and the last values are the bag's counts (``source`` ``'diagnostics (node started in the
    bag)'``). Otherwise the counts are the counters' increases from the first recorded status
    on (``'diagnostics increase from t = ... s'``; returns before it are not attributed).
    A counter that goes down (a restarted node) adds its new value.
    """
    pairs = [(t, {k: _int(d.get(k)) for k in COUNT_KEYS}) for t, d in zip(diag_t, diags)]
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


def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _int(v: Any) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


# --------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------
def _clean(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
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
    """The controller's setpoint (target frame) and where it came from."""
    if s.setpoint_topic is not None and math.isfinite(s.setpoint_topic):
        return float(s.setpoint_topic), '/setpoint'
    sp = _float(s.controller_last.get('setpoint_m'))
    if math.isfinite(sp):
        return sp, 'controller diagnostics'
    xe = s.state.get('x_err')
    if xe is not None and s.est_t.size >= 2 and s.state_t.size:
        ok = (s.state_t >= s.est_t[0]) & (s.state_t <= s.est_t[-1]) & np.isfinite(xe)
        if ok.any():
            est = np.interp(s.state_t[ok], s.est_t, s.est_x)
            return float(np.median(est - xe[ok])), 'estimate - x_err'
    return None, 'unknown'


def _position(s: BagSeries, target: float | None) -> tuple[np.ndarray, np.ndarray, str]:
    if s.truth_t.size and target is not None:
        return s.truth_t, s.truth_x - target, 'truth'
    return s.est_t, s.est_x, 'estimate'


def _failsafe_time(s: BagSeries) -> tuple[float, str]:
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
    else:
        sp_src = '--setpoint'
    t, x, pos_src = _position(s, target_position)
    out: dict[str, Any] = {
        'bag': s.name, 'namespace': s.namespace, 'message_count': s.message_count,
        'setpoint_m': setpoint, 'setpoint_source': sp_src,
        'target_position_m': target_position, 'target_position_source': target_src,
        'position_source': pos_src,
    }
    var = s.range_var[np.isfinite(s.range_var) & (s.range_var >= 0.0)]
    noise_std = float(np.sqrt(np.median(var))) if var.size else 0.0
    if t.size and setpoint is not None:
        m = step_response_metrics(t, x, setpoint, float(x[0]), late_window=LATE_WINDOW_S,
                                  noise_std=noise_std)
        out.update({
            'initial_position_m': float(x[0]),
            'final_position_m': float(x[-1]),
            'final_error_m': m['final_error'],
            'steady_state_error_m': float(np.mean(x[t >= t[-1] - LATE_WINDOW_S]) - setpoint),
            'overshoot_m': m['overshoot'],
            'settling_time_s': (None if m['settling_time_s'] is None
                                else m['settling_time_s'] - float(t[0])),
            'settling_band_m': m['settling_band'],
            'settling_band_rule': m['settling_band_rule'] + (
                ' from the /sonar/range variance' if m['settling_band_rule'] != '2 % of step'
                else ''),
            'iae_m_s': m['iae'],
            'late_p2p_m': m['late_p2p'],
            'duration_s': m['duration_s'],
        })
    elif t.size == 0:
        raise AnalysisError(f'{s.name}: no position data (/truth/odom or /range_estimate)')
    if s.cmd_t.size:
        late = s.cmd_t >= s.cmd_t[-1] - LATE_WINDOW_S
        out['late_propeller_std_rad_s'] = float(np.std(s.cmd[late]))
        out['propeller_total_variation_rad_s'] = float(np.sum(np.abs(np.diff(s.cmd))))
    if s.truth_t.size >= 2 and s.est_t.size and target_position is not None:
        ok = (s.est_t >= s.truth_t[0]) & (s.est_t <= s.truth_t[-1])
        if ok.any():
            tx = np.interp(s.est_t[ok], s.truth_t, s.truth_x) - target_position
            tv = np.interp(s.est_t[ok], s.truth_t, s.truth_v)
            out['estimator'] = {
                'samples': int(ok.sum()),
                'position_rmse_m': float(np.sqrt(np.mean((s.est_x[ok] - tx) ** 2))),
                'velocity_rmse_m_s': float(np.sqrt(np.mean((s.est_v[ok] - tv) ** 2))),
                'position_max_abs_error_m': float(np.max(np.abs(s.est_x[ok] - tx))),
            }
    last = s.estimator_last
    out['sonar'] = {
        'returns': int(s.range_t.size),
        'invalid_nonfinite': int(np.sum(~np.isfinite(s.range_z))),
        **{k: s.estimator_counts[k] for k in COUNT_KEYS},
        'counts_source': s.estimator_counts['source'],
        'node_total_accepted': _int(last.get('accepted')),
        'last_nis': _float(last.get('nis')),
        'gate_threshold': _float(last.get('gate_threshold')),
    }
    ft, src = _failsafe_time(s)
    out['failsafe_time_s'] = ft
    out['failsafe_source'] = src
    out['failsafe_cycles'] = _int(s.controller_last.get('failsafe_cycles'))
    return _clean(out)


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
def _plots(runs: list[tuple[BagSeries, dict[str, Any]]], out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    multi = len(runs) > 1
    t0s = [_t0(s) for s, _ in runs]
    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # position and setpoint
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        t, x, src = _position(s, m.get('target_position_m'))
        ax.plot(t - t0, x, color=c, lw=1.3,
                label=f'{s.name} ({src})' if multi else f'position ({src})')
        if m.get('setpoint_m') is not None:
            ax.axhline(m['setpoint_m'], color=c, ls='--', lw=1,
                       label=f'{s.name} setpoint' if multi else 'setpoint')
    ax.set(xlabel='time [s]', ylabel='position in target frame [m]',
           title='Vehicle position and setpoint')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'position.png')

    # propeller speed
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        ax.plot(s.cmd_t - t0, s.cmd, color=colors[i % len(colors)], lw=0.8,
                label=s.name if multi else 'propeller command')
    ax.set(xlabel='time [s]', ylabel='propeller speed [rad/s]', title='Propeller command')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'propeller.png')

    # sliding surface (Fig. 4)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = {'sigma': '-', 'lambda1_x_err': '--', 'lambda2_z': ':'}
    labels = {'sigma': r'$\sigma$', 'lambda1_x_err': r'$\lambda_1\tilde{x}$',
              'lambda2_z': r'$\lambda_2 z$'}
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        for key, ls in styles.items():
            if key in s.state:
                c = colors[i % len(colors)] if multi else colors[list(styles).index(key)]
                ax.plot(s.state_t - t0, s.state[key], color=c, ls=ls, lw=1.2,
                        label=f'{s.name} {labels[key]}' if multi else labels[key])
    ax.axhline(0.0, color='k', lw=0.6)
    ax.set(xlabel='time [s]', ylabel='sliding-surface terms [m/s]',
           title='Sliding surface terms (cf. paper Fig. 4)')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'sliding_surface.png')

    # estimate vs truth
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for i, ((s, m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        sd = np.sqrt(np.clip(s.est_var, 0.0, None))
        name = f'{s.name} ' if multi else ''
        ax.fill_between(s.est_t - t0, s.est_x - 2 * sd, s.est_x + 2 * sd, color=c, alpha=0.25,
                        lw=0, label=f'{name}estimate $\\pm 2\\sigma$')
        ax.plot(s.est_t - t0, s.est_x, color=c, lw=1, label=f'{name}estimate')
        tp = m.get('target_position_m')
        if s.truth_t.size and tp is not None:
            ax.plot(s.truth_t - t0, s.truth_x - tp, color='k' if not multi else c, ls='--',
                    lw=1, label=f'{name}truth')
            if s.est_t.size:
                err = s.est_x - (np.interp(s.est_t, s.truth_t, s.truth_x) - tp)
                ax2.plot(s.est_t - t0, err, color=c, lw=0.8, label=f'{name}error')
                ax2.fill_between(s.est_t - t0, -2 * sd, 2 * sd, color=c, alpha=0.2, lw=0,
                                 label=f'{name}$\\pm 2\\sigma$')
    errs = [np.abs(s.est_x - (np.interp(s.est_t, s.truth_t, s.truth_x) - m['target_position_m']))
            for s, m in runs if s.est_t.size and s.truth_t.size
            and m.get('target_position_m') is not None]
    if errs:
        lim = 1.5 * max(float(np.percentile(e, 99)) for e in errs)
        if lim > 0:
            ax2.set_ylim(-lim, lim)
    ax.set(ylabel='position in target frame [m]', title='Range estimate vs truth')
    ax2.set(xlabel='time [s]', ylabel='estimate - truth [m]')
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    save(fig, 'estimate.png')

    # NIS with gate
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, ((s, _m), t0) in enumerate(zip(runs, t0s)):
        c = colors[i % len(colors)]
        name = f'{s.name} ' if multi else ''
        ax.plot(s.diag_t - t0, s.nis, color=c, marker='.', ms=3, lw=0.8, label=f'{name}NIS')
        if s.gate.size:
            ax.plot(s.diag_t - t0, s.gate, color=c, ls='--', lw=1, label=f'{name}gate')
    ax.set_yscale('symlog', linthresh=1.0)
    ax.set(xlabel='time [s]', ylabel='NIS', title='Normalised innovation squared and gate')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, 'nis.png')
    return written


def _t0(s: BagSeries) -> float:
    starts = [a[0] for a in (s.truth_t, s.est_t, s.range_t, s.cmd_t) if a.size]
    return float(min(starts)) if starts else 0.0


# --------------------------------------------------------------------------------------
# API and CLI
# --------------------------------------------------------------------------------------
def analyze_bag(path: str | os.PathLike[str], *, setpoint: float | None = None,
                target_position: float | None = None, out_dir: str | os.PathLike[str] | None
                = None, compare: Iterable[str | os.PathLike[str]] = (),
                progress: bool | None = None, namespace: str | None = None) -> dict[str, Any]:
    """Metrics of ``path`` (and of the ``compare`` bags); plots and metrics.json in ``out_dir``.

    ``namespace`` (``/auv1``) analyses that vehicle of each bag; without it a bag holding
    several vehicles (``auv-servo run --vehicles N``) gives one section per vehicle, overlaid
    in the plots like ``compare`` bags.

    Returns
    -------
    dict
        The metrics of ``path``; with ``compare`` or several vehicles, ``{'bags': [metrics,
        ...]}`` as written to ``metrics.json`` (the first entry is ``path``, vehicle 1).

    Raises
    ------
    BagError
        Unreadable, truncated or corrupted bag (one-line message).
    AnalysisError
        Bag without the needed data.
    """
    runs = []
    for i, p in enumerate([path, *compare]):
        if namespace is None:
            series = list(load_fleet(p, progress=progress).values())
        else:
            series = [load_series(p, progress=progress, namespace=namespace)]
        for s in series:
            sp = setpoint
            if sp is None and i > 0 and derive_setpoint(s)[0] is None:
                # e.g. a reestimated bag: same run, same setpoint
                sp = next((m.get('setpoint_m') for r, m in runs if r.namespace == s.namespace),
                          runs[0][1].get('setpoint_m'))
            runs.append((s, compute_metrics(s, setpoint=sp, target_position=target_position)))
    result: dict[str, Any] = runs[0][1] if len(runs) == 1 else {'bags': [m for _, m in runs]}
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        plots = _plots(runs, out)
        doc = {'bags': [m for _, m in runs], 'plots': [p.name for p in plots]}
        (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n')
    return result


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``auv-servo analyze``."""
    parser.add_argument('bag', metavar='BAG', help='bag folder or .mcap file')
    parser.add_argument('--out', metavar='DIR', default=None,
                        help='output directory for metrics.json and PNG plots '
                             '(default: out/analysis/<bag name>)')
    parser.add_argument('--compare', metavar='BAG2', nargs='+', default=[],
                        help='further bags overlaid on the same plots')
    parser.add_argument('--setpoint', metavar='M', type=float, default=None,
                        help='setpoint in the target frame [m] (default: from the bag)')
    parser.add_argument('--target-position', metavar='M', type=float, default=None,
                        help='sonar target position in odom [m] (default: derived)')
    parser.add_argument('--namespace', metavar='NS', default=None,
                        help='analyse the vehicle in namespace NS (e.g. /auv1); default: '
                             'every vehicle of the bag, one section each')


def _fmt(v: Any, unit: str = '', spec: str = '.4f') -> str:
    if v is None:
        return 'n/a'
    return f'{v:{spec}}{unit}'


def run(args: argparse.Namespace) -> int:
    """``auv-servo analyze``."""
    for name in ('setpoint', 'target_position'):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise AnalysisError(f'--{name.replace("_", "-")} must be finite, got {v}')
    out = Path(args.out) if args.out else Path('out') / 'analysis' / Path(args.bag).name
    try:
        analyze_bag(args.bag, setpoint=args.setpoint, target_position=args.target_position,
                    out_dir=out, compare=args.compare,
                    namespace=getattr(args, 'namespace', None))
    except BagError as exc:
        raise AnalysisError(str(exc).splitlines()[0] if str(exc) else 'bad bag') from None
    doc = json.loads((out / 'metrics.json').read_text())
    for m in doc['bags']:
        est = m.get('estimator') or {}
        sonar = m['sonar']
        rows = [
            ('bag', m['bag']), ('namespace', m.get('namespace', '/')),
            ('messages', str(m['message_count'])),
            ('setpoint', f"{_fmt(m['setpoint_m'], ' m', '+.3f')} ({m['setpoint_source']})"),
            ('final error', _fmt(m.get('final_error_m'), ' m', '+.4f')),
            ('steady-state error (last 10 s)', _fmt(m.get('steady_state_error_m'), ' m', '+.4f')),
            ('overshoot', _fmt(m.get('overshoot_m'), ' m')),
            ('settling time', format_settling(m) if 'settling_band_m' in m else '-'),
            ('IAE', _fmt(m.get('iae_m_s'), ' m s', '.3f')),
            ('late propeller std', _fmt(m.get('late_propeller_std_rad_s'), ' rad/s', '.2f')),
            ('propeller total variation', _fmt(m.get('propeller_total_variation_rad_s'),
                                               ' rad/s', '.0f')),
            ('estimator position RMSE', _fmt(est.get('position_rmse_m'), ' m')),
            ('estimator velocity RMSE', _fmt(est.get('velocity_rmse_m_s'), ' m/s')),
            ('sonar accepted/rejected/invalid',
             f"{sonar['accepted']}/{sonar['rejected']}/{sonar['invalid']}"
             f" of {sonar['returns']} returns in the bag ({sonar['counts_source']}; "
             f"non-finite returns {sonar['invalid_nonfinite']})"),
            ('failsafe time', f"{_fmt(m['failsafe_time_s'], ' s', '.2f')} "
                              f"({m['failsafe_source']})"),
        ]
        width = max(len(k) for k, _ in rows)
        for k, v in rows:
            print(f'{k:<{width}}  {v}')
        print()
    print(f'metrics: {out / "metrics.json"}   plots: ' + ', '.join(doc['plots']))
    return 0
