"""``auv-servo reestimate``: rerun the range estimator over a recorded bag with other tunings.

Runs the node's own :class:`~auv_sonar_servo.estimator_pipeline.EstimatorPipeline` over the
recorded ``/sonar/range`` (screening by frame, radiation type, stamp order and rate; frozen
detection; validity against each message's own min_range / max_range; gate, filter,
re-acquisition; coast), so a bag of the node re-estimated with the node's parameters gives the
node's counts and estimates, and writes a new bag with the original ``/sonar/range`` and
``/truth/odom`` plus the new
``/range_estimate`` (nav_msgs/Odometry, target frame), ``range_estimator/return_status`` (one
status per return, as the node publishes it) and ``/diagnostics`` (at ``diagnostics_rate_hz`` of
stamp time), so ``auv-servo analyze A --compare B`` compares tunings. Its counts are
:func:`auv_sonar_servo.return_counts.count_returns` of those statuses, the definition ``run``
and ``analyze`` use; they cover every return in the bag (the live node may have taken in fewer:
returns before it was active, or before the recording started, are not in its counts).
``--namespace /auv1`` takes one vehicle of a multi-vehicle bag (its ``/auv1/...`` topics, kept
under those names in the new bag).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any, Callable

import yaml

from auv_msgs_util.namespaces import (diagnostic_name, node_section, normalize_namespace,
                                      prefixed_frame, resolve_frame_prefix, topic_in)
from auv_sonar_servo.topics import namespaces_in
from auv_msgs_util.errors import UserError
from auv_msgs_util.rosbag2_mcap import (BagError, Rosbag2Writer, message_definition, open_bag,
                                        prepare_bag_dir)
from auv_msgs_util.stop_signals import EXIT_INCOMPLETE, StopSignals
from auv_plant_sim.analysis.reestimate_args import add_arguments

__all__ = ['ReestimateError', 'add_arguments', 'load_params', 'reestimate',
           'resolve_params', 'run', 'shipped_params_file']

COPIED_TOPICS = ('/sonar/range', '/truth/odom')
EXTRA_FIELDS = ('max_range_variance', 'coast_timeout_s', 'diagnostics_rate_hz', 'frame_id',
                'frame_prefix', 'expected_frame_id', 'expected_radiation_type', 'max_rate_hz',
                'frozen_count', 'frozen_is_invalid', 'confirm_count')


class ReestimateError(UserError):
    """Bad input to ``auv-servo reestimate`` (one-line message, exit 2)."""


#: Parameters every rclpy node has (and ``ros2 param dump`` lists); they do not affect estimation.
ROS_NODE_PARAMETERS = ('use_sim_time', 'start_type_description_service', 'qos_overrides',
                       'autostart')


def _defaults() -> dict[str, Any]:
    from auv_msgs_util.ros_params import COMMON_PARAMS
    from auv_sonar_servo.range_estimator_node import PARAMS
    return {p.name: p.default for p in tuple(PARAMS) + COMMON_PARAMS}


def shipped_params_file() -> Path:
    """The shipped ``config/range_estimator.yaml`` (what docs/nodes.md starts the node with)."""
    from auv_plant_sim.scenario.files import config_dir
    return config_dir() / 'range_estimator.yaml'


def _read_node_params(params_file: str | Path) -> dict[str, Any]:
    """The ``range_estimator: ros__parameters`` mapping of a ROS parameter file (or a
    ``ros2 param dump /range_estimator``)."""
    try:
        doc = yaml.safe_load(Path(params_file).read_text(encoding='utf-8'))
    except OSError as exc:
        raise ReestimateError(f'--params {params_file}: cannot be read ({exc.strerror})') \
            from None
    except yaml.YAMLError as exc:
        raise ReestimateError(f'{params_file} is not valid YAML: '
                              f'{str(exc).splitlines()[0]}') from None
    node = node_section(doc, 'range_estimator')
    if node is None and isinstance(doc, dict):
        node = (doc.get('/**') or {}).get('ros__parameters') if isinstance(doc.get('/**'),
                                                                           dict) else None
    if not isinstance(node, dict):
        raise ReestimateError(f'{params_file} has no range_estimator: ros__parameters '
                              'mapping')
    return node


def resolve_params(params_file: str | None = None,
                   sets: list[str] = ()) -> tuple[dict[str, Any], str, list[str]]:
    """The estimator parameters ``reestimate`` uses, the base they start from, the names ignored.

    The base is what the node would run with: ``params_file`` over the node's code defaults
    (like ``--ros-args --params-file FILE``), or, without one, the shipped
    ``config/range_estimator.yaml``; ``--set NAME=VALUE`` items apply on top. Every parameter the
    node declares is accepted (a ``ros2 param dump`` of the running node loads); the ones that do
    not change estimation (screening, STALE, the ROS node parameters) are returned as ignored.
    An undeclared name raises :class:`ReestimateError`.

    Returns
    -------
    values : dict
        Parameter values by name.
    base : str
        e.g. ``'node defaults + dump.yaml'``.
    ignored : list of str
        Names given that do not affect the re-estimation.
    """
    from auv_sonar_servo.estimator_pipeline import FILTER_FIELDS
    values = _defaults()
    used = set(FILTER_FIELDS) | set(EXTRA_FIELDS)
    declared = set(values) | set(ROS_NODE_PARAMETERS)
    updates: list[tuple[str, Any, str]] = []
    if params_file:
        base = f'node defaults + {params_file}'
        source = params_file
    else:
        source = str(shipped_params_file())
        base = f'node defaults + {source} (shipped)'
    updates += [(str(k), v, source) for k, v in _read_node_params(source).items()]
    for item in sets:
        name, sep, text = item.partition('=')
        if not sep or not name:
            raise ReestimateError(f'--set {item!r} is not of the form NAME=VALUE')
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            value = text
        if isinstance(value, str) and value.lower() in ('inf', '+inf', '.inf'):
            value = math.inf
        updates.append((name.strip(), value, '--set'))
    ignored: list[str] = []
    for name, value, src in updates:
        if name not in declared:
            raise ReestimateError(f'{src}: unknown range_estimator parameter {name!r} '
                                  f'(known: {", ".join(sorted(declared))})')
        if name not in used:
            if name not in ignored:
                ignored.append(name)
            continue
        default = values[name]
        if isinstance(default, bool):
            if not isinstance(value, bool):
                raise ReestimateError(f'{name} = {value!r} is not allowed: must be true or '
                                      'false')
            values[name] = value
            continue
        if isinstance(value, bool):
            raise ReestimateError(f'{name} = {value!r} is not allowed: must be a number')
        if isinstance(default, str):
            values[name] = str(value)
            continue
        if not isinstance(value, (int, float)):
            raise ReestimateError(f'{name} = {value!r} is not allowed: must be a number')
        if isinstance(default, int):
            if float(value) != int(value):
                raise ReestimateError(f'{name} = {value!r} is not allowed: must be an '
                                      'integer')
            value = int(value)
        else:
            value = float(value)
        values[name] = value
    for name in ('coast_timeout_s', 'diagnostics_rate_hz'):
        v = values[name]
        if not (math.isfinite(v) and v > 0 or (name == 'coast_timeout_s' and v == 0)):
            raise ReestimateError(f'{name} = {v!r} is not allowed: must be a finite number > 0')
    return values, base, ignored


def load_params(params_file: str | None = None, sets: list[str] = ()) -> dict[str, Any]:
    """The parameter values of :func:`resolve_params`."""
    return resolve_params(params_file, sets)[0]


def _estimator_params(values: dict[str, Any]) -> Any:
    from auv_sonar_servo.estimator_pipeline import estimator_params
    try:
        return estimator_params(values)
    except (TypeError, ValueError) as exc:
        raise ReestimateError(str(exc).splitlines()[0]) from None


def _screening_params(values: dict[str, Any], frame_prefix: str = '') -> Any:
    from auv_sonar_servo.estimator_pipeline import screening_params
    try:
        return screening_params(values, frame_prefix)
    except (TypeError, ValueError) as exc:
        raise ReestimateError(str(exc).splitlines()[0]) from None


def reestimate(bag: str, out: str, values: dict[str, Any], *, overwrite: bool = False,
               should_stop: Callable[[], bool] | None = None,
               namespace: str | None = None) -> dict[str, Any]:
    """Rerun the estimator over ``bag`` and write ``out``; returns counts and the RMSE.

    ``namespace`` selects the vehicle of a multi-vehicle bag (default: the bag's only one).

    Stops early, with a finalised bag of the part done (``stopped_early``), when
    ``should_stop()`` returns true; a write failure (disk full) ends it with the kept prefix
    completed and ``recording['complete']`` false.
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from nav_msgs.msg import Odometry
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from auv_msgs_util.cdr import decode_range_return
    from auv_plant_sim.analysis.metrics import compute_metrics
    from auv_plant_sim.analysis.series import load_series
    from auv_sonar_servo.estimator_pipeline import (SCREENED_NAMES, EstimatorPipeline,
                                                    SonarReturn, diagnostic_report)
    from auv_sonar_servo.return_counts import RETURN_STATUS_TOPIC, STATUS_FIELDS, ReturnTally

    params = _estimator_params(values)
    reader = open_bag(bag)        # summary only: the data are read once, below
    info = reader.info
    ns = bag_namespace(bag, list(info.topics), namespace)
    sonar_topic, estimate_topic = topic_in(ns, 'sonar/range'), topic_in(ns, 'range_estimate')
    status_topic = topic_in(ns, RETURN_STATUS_TOPIC)
    tally = ReturnTally()         # the statuses written to status_topic
    copied = tuple(topic_in(ns, t.lstrip('/')) for t in COPIED_TOPICS)
    prefix = resolve_frame_prefix(str(values.get('frame_prefix', '')), ns)
    pipe = EstimatorPipeline(params, _screening_params(values, prefix))
    est = pipe.estimator
    diag_period_ns = int(round(1e9 / float(values['diagnostics_rate_hz'])))
    frame_id = prefixed_frame(prefix, str(values['frame_id']))
    writer = Rosbag2Writer(out, overwrite=overwrite)
    stopped = False
    try:
        for topic in copied:
            ti = info.topics.get(topic)
            if ti is not None:
                writer.add_topic(topic, ti.type_name, schema_text=ti.schema_text or None,
                                 qos_profiles_yaml=ti.offered_qos_profiles,
                                 type_hash=ti.type_hash)
        for topic, type_name in ((estimate_topic, 'nav_msgs/msg/Odometry'),
                                 (status_topic, 'sensor_msgs/msg/JointState'),
                                 ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')):
            ti = info.topics.get(topic)
            if ti is not None and ti.type_name == type_name:
                writer.add_topic(topic, type_name, schema_text=ti.schema_text or None,
                                 qos_profiles_yaml=ti.offered_qos_profiles,
                                 type_hash=ti.type_hash)
            else:
                writer.add_topic(topic, type_name, schema_text=message_definition(type_name))
        next_diag = None
        reported: dict[str, int] = {}
        odom = Odometry()
        odom.header.frame_id = frame_id
        odom.child_frame_id = prefixed_frame(prefix, 'base_link')
        odom.pose.pose.orientation.w = 1.0
        status_msg = JointState(name=list(STATUS_FIELDS))
        for m in reader.messages(copied):
            if should_stop is not None and should_stop():
                stopped = True
                break
            writer.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)
            if m.topic != sonar_topic:
                continue
            try:
                stamp_ns, z, rmin, rmax, sonar_frame, kind, var = decode_range_return(m.data)
            except Exception:
                raise ReestimateError(f'{bag}: a {sonar_topic} message does not decode') \
                    from None
            sec, nsec = divmod(stamp_ns, 10**9)
            variance = var if est.params.uses_variance else 0.0
            step = pipe.step(SonarReturn(stamp_ns, z, rmin, rmax, sonar_frame, kind, variance))
            if step.publish:
                odom.header.stamp.sec, odom.header.stamp.nanosec = sec, nsec
                odom.pose.pose.position.x = -float(est.range)
                odom.twist.twist.linear.x = -float(est.range_rate)
                pc = [0.0] * 36
                pc[0] = float(est.P[0, 0])
                tc = [0.0] * 36
                tc[0] = float(est.P[1, 1])
                odom.pose.covariance = pc
                odom.twist.covariance = tc
                writer.write(estimate_topic, serialize_message(odom), m.log_time_ns)
            tally.add(step.status, step.publish)
            status_msg.header.stamp.sec, status_msg.header.stamp.nanosec = sec, nsec
            status_msg.position = [float(step.status), float(bool(step.publish)),
                                   float(step.nis)]
            writer.write(status_topic, serialize_message(status_msg), m.log_time_ns)
            if next_diag is None:
                next_diag = stamp_ns + diag_period_ns
            elif stamp_ns >= next_diag:
                next_diag += diag_period_ns * max(1, (stamp_ns - next_diag) // diag_period_ns
                                                  + 1)
                screened = {k: int(pipe.counts[k]) for k in SCREENED_NAMES}
                level, message, kv = diagnostic_report(
                    pipe, age_s=0.0, stale_timeout_s=math.inf,
                    dropped_since={k: n - reported.get(k, 0) for k, n in screened.items()})
                reported = screened
                status = DiagnosticStatus(name=diagnostic_name(ns, 'range_estimator'),
                                          hardware_id='sonar',
                                          level=bytes([level]), message=message)
                status.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
                arr = DiagnosticArray()
                arr.header.stamp.sec, arr.header.stamp.nanosec = sec, nsec
                arr.status = [status]
                writer.write('/diagnostics', serialize_message(arr), m.log_time_ns)
    except BagError:
        if writer.error is None:
            raise
    finally:
        writer.close()
    try:
        metrics = compute_metrics(load_series(out, progress=False, namespace=ns),
                                  setpoint=0.0)
    except BagError:
        if writer.error is None:
            raise
        metrics = {}
    return {**tally.counts(), 'returns_in_bag': info.topics[sonar_topic].message_count,
            'position_rmse_m': metrics.get('estimate_rmse_m'),
            'velocity_rmse_m_s': (metrics.get('estimator') or {}).get('velocity_rmse_m_s'),
            'out': str(out), 'stopped_early': stopped,
            'recording': {'complete': writer.error is None,
                          'messages_kept': writer.messages_kept,
                          'messages_received': writer.messages_offered,
                          'error': None if writer.error is None else str(writer.error)}}


def bag_namespace(bag: str, topics: list[str], namespace: str | None) -> str:
    """The vehicle namespace to re-estimate: ``namespace`` if the bag has its sonar, else
    the bag's only vehicle; ReestimateError naming ``--namespace`` otherwise."""
    found = namespaces_in(topics)
    if namespace is not None:
        ns = normalize_namespace(namespace)
        if ns not in found:
            raise ReestimateError(f'--namespace {namespace}: {bag} has no '
                                  f'{topic_in(ns, "sonar/range")} topic (vehicles in the bag: '
                                  f'{", ".join(found) or "none"})')
        return ns
    if not found:
        raise ReestimateError(f'{bag} has no /sonar/range topic')
    if len(found) > 1:
        raise ReestimateError(f'{bag} holds {len(found)} vehicles ({", ".join(found)}): '
                              'choose one with --namespace')
    return found[0]


def run(args: argparse.Namespace) -> int:
    """``auv-servo reestimate``."""
    values, base, ignored = resolve_params(args.params, args.set)
    _estimator_params(values)
    _screening_params(values)
    out = args.out or str(Path(args.bag).resolve()) + '_reestimated'
    try:
        prepare_bag_dir(out, overwrite=args.overwrite)
        open_bag(args.bag)        # summary only: bad input fails before an output exists
    except BagError as exc:
        raise ReestimateError(str(exc).splitlines()[0] if str(exc) else 'bad bag') from None
    with StopSignals() as stop:
        try:
            r = reestimate(args.bag, out, values, overwrite=args.overwrite, should_stop=stop,
                           namespace=getattr(args, 'namespace', None))
        except BagError as exc:
            raise ReestimateError(str(exc).splitlines()[0] if str(exc) else 'bad bag') \
                from None
    from auv_sonar_servo.estimator_pipeline import FILTER_FIELDS
    print(f'base: {base}' + (f'; --set {", ".join(args.set)}' if args.set else ''))
    if ignored:
        print('ignored (no effect on re-estimation): ' + ', '.join(ignored))
    print('parameters: ' + ', '.join(f'{k}={values[k]}' for k in FILTER_FIELDS))
    from auv_sonar_servo.return_counts import describe_counts
    whole = ('every return in the bag' if r['returns'] == r['returns_in_bag']
             else f"of {r['returns_in_bag']} in the bag")
    print('sonar accepted/rejected/invalid: ' + describe_counts(
        r, f'returns re-estimated ({whole})'))
    rmse = r['position_rmse_m']
    print('position RMSE vs truth: ' + ('n/a (no /truth/odom)' if rmse is None
                                       else f'{rmse:.4f} m'))
    if not r['recording']['complete']:
        print(f"auv-servo: error: reestimated bag incomplete: {r['recording']['error']}",
              file=sys.stderr)
        return EXIT_INCOMPLETE
    print(f'bag: {out}')
    if r['stopped_early']:
        print(f'auv-servo: stopped early by {stop.name}; {out} holds the part done, finalised',
              file=sys.stderr)
        return stop.exit_status()
    return 0
