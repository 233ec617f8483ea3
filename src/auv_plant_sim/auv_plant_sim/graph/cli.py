"""``auv-servo run``: the command line of :func:`auv_plant_sim.graph.run.run_scenario`.

Isolation: by default the graph runs on a ROS domain of its own (``auv_msgs_util.ros_domain``:
no other process on the machine uses it) with localhost-only discovery, so concurrent runs and
a graph already running never cross-talk. ``--visible`` / ``--domain N`` put it on a shared
domain instead, where a foreign publisher on one of the graph's topics stops the run with a
one-line error rather than being mixed in. Writes ``OUT/metrics.json`` and records
``OUT/bag``; exit statuses in docs/failure_behaviour.md, "Exit statuses".
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

from auv_msgs_util.errors import UserError
from auv_msgs_util.foxglove_channels import check_max_rate
from auv_plant_sim.metrics.step import format_settling, segment_table
from auv_msgs_util.ros_domain import (DomainLease, DomainUnavailableError, acquire_domain,
                                      parse_domain_id, user_domain)
from auv_msgs_util.rosbag2_mcap import BagError, prepare_bag_dir
from auv_msgs_util.stop_signals import EXIT_INCOMPLETE, StopSignals
from auv_plant_sim.scenario.model import load_scenario
from auv_plant_sim.graph.fleet import fleet_size, vehicle_scenarios
from auv_plant_sim.graph.graph import GraphError
from auv_plant_sim.graph.args import (DEFAULT_SCENARIO, DISCOVERY_WAIT_S, GRAPH_FAILURE_EXIT,
                                      STALL_TIMEOUT_S, add_arguments)
from auv_plant_sim.graph.run import RunResult, run_scenario
from auv_sonar_servo.return_counts import describe_counts

__all__ = ['DEFAULT_SCENARIO', 'GRAPH_FAILURE_EXIT', 'add_arguments', 'check_out', 'select_domain',
           'run']


def _print_metrics(metrics: dict[str, Any]) -> None:
    segments = metrics.get('segments') or []
    multi = len(segments) > 1
    rows = [('scenario', metrics['scenario']), ('mode', metrics['mode']),
            ('simulated time', f"{metrics['duration_s']:.2f} s"),
            ('wall time', f"{metrics['wall_time_s']:.2f} s"),
            ('real-time factor', f"{metrics['real_time_factor']:.1f}x"),
            ('final error', f"{metrics['final_error_m']:+.4f} m"),
            ('overshoot' + (' (largest segment)' if multi else ''),
             f"{metrics['overshoot_m']:.4f} m"),
            ('settling time' + (' (last segment, from its start)' if multi else ''),
             format_settling(metrics)),
            ('IAE' + (' (sum of segments)' if multi else ''), f"{metrics['iae_m_s']:.3f} m s"),
            ('late propeller std', f"{metrics['late_propeller_std_rad_s']:.2f} rad/s"),
            ('sonar accepted/rejected/invalid',
             describe_counts(metrics['estimator_counts'], 'returns the estimator took in')),
            ('failsafe cycles', str(metrics['failsafe_cycles']))]
    faults = metrics.get('estimator_faults') or {}
    if any(faults.values()):
        rows.insert(-1, ('sonar faults acted on',
                         f"low quality {faults['low_quality']} dropped, multipath "
                         f"{faults['multipath_suspected']} re-acquires refused"))
    if 'ros_domain_id' in metrics:
        rows.append(('ROS domain', f"{metrics['ros_domain_id']} "
                                   f"({metrics.get('isolation', 'given')})"))
    width = max(len(k) for k, _ in rows)
    for key, value in rows:
        print(f'{key:<{width}}  {value}')
    if multi:
        print(segment_table(segments))
    if len(metrics.get('vehicles', ())) > 1:
        print(f"{'vehicle':<8} {'seed':>6} {'final error':>12} {'overshoot':>10} "
              f"{'settling':>9} {'IAE':>8}  sonar a/r/i")
        for v in metrics['vehicles']:
            settle = v['settling_time_s']
            settle = f'{settle:.2f} s' if settle is not None and math.isfinite(settle) else 'never'
            print(f"{v['namespace']:<8} {v['seed']:>6} {v['final_error_m']:>+10.4f} m "
                  f"{v['overshoot_m']:>8.4f} m {settle:>9} {v['iae_m_s']:>8.3f}  "
                  '{accepted}/{rejected}/{invalid}'.format(**v['estimator_counts']))


def select_domain(visible: bool, domain: str | None) -> tuple[int, DomainLease | None, str]:
    """The run's domain, the lease holding it (private mode) and a header line describing it.

    Private (default): a leased domain no other process uses, localhost-only discovery (set in
    this process's environment before ``rclpy.init``). ``visible``: the shell's domain and
    discovery settings. ``domain``: that domain, discovery as the shell's.
    """
    if domain is not None:
        number = parse_domain_id(domain, '--domain')
        return number, None, f'ROS domain {number} (visible, --domain)'
    if visible:
        number = user_domain()
        return number, None, f'ROS domain {number} (visible: this shell\'s ROS_DOMAIN_ID)'
    lease = acquire_domain()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.pop('ROS_STATIC_PEERS', None)
    return (lease.domain_id, lease,
            f'ROS domain {lease.domain_id} (private: no other process uses it; localhost '
            'discovery; --visible to watch it)')


def check_out(out: Path, *, record: bool, overwrite: bool) -> Path | None:
    """The run's bag folder ``OUT/bag`` (None without ``record``) once ``out`` may take the
    run: a recording there is replaced only with ``overwrite`` (:func:`prepare_bag_dir`), and
    without ``overwrite`` a run that records nothing does not put its metrics.json beside
    another run's bag either (UserError, one line; nothing is written)."""
    bag = out / 'bag'
    if record:
        try:
            prepare_bag_dir(bag, overwrite=overwrite)
        except BagError as exc:
            raise UserError(str(exc)) from None
        return bag
    if not overwrite and bag.is_dir() and any(bag.iterdir()):
        raise UserError(f'bag directory {bag} already exists and is not empty (refusing to '
                        "replace its run's metrics.json with --no-record; --overwrite "
                        'replaces it)')
    return None


def run(args: argparse.Namespace) -> int:
    """``auv-servo run``."""
    scenario = load_scenario(args.scenario)
    if getattr(args, 'params_file', None):
        from auv_plant_sim.scenario.overrides import apply_overrides
        from auv_plant_sim.tune.params import params_file_overrides
        scenario = apply_overrides(scenario, params_file_overrides(args.params_file),
                                   where='--params-file')
    if getattr(args, 'set', None):
        from auv_plant_sim.scenario.overrides import apply_overrides, parse_sets
        scenario = apply_overrides(scenario, parse_sets(args.set))
    n_vehicles = fleet_size(scenario, getattr(args, 'vehicles', None))
    vehicle_scenarios(scenario, n_vehicles)    # a bad vehicle override is refused before a run
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f'--duration = {args.duration} is not allowed: must be > 0 (s)')
    stall_timeout = getattr(args, 'stall_timeout', STALL_TIMEOUT_S)
    if not (stall_timeout > 0 and math.isfinite(stall_timeout)):
        raise UserError(f'--stall-timeout = {stall_timeout} is not allowed: must be > 0 '
                         '(s)')
    visible = getattr(args, 'visible', False) or getattr(args, 'domain', None) is not None
    discovery_wait = getattr(args, 'discovery_wait', None)
    if discovery_wait is not None and not visible:
        raise UserError('--discovery-wait is not allowed without --visible or --domain: a '
                        'private domain has no foreign publishers to look for')
    discovery_wait = DISCOVERY_WAIT_S if discovery_wait is None else discovery_wait
    if not (discovery_wait >= 0 and math.isfinite(discovery_wait)):
        raise UserError(f'--discovery-wait = {discovery_wait} is not allowed: must be a finite '
                        'number >= 0 (s)')
    bag = check_out(args.out, record=not args.no_record, overwrite=args.overwrite)
    try:
        domain, lease, header = select_domain(getattr(args, 'visible', False),
                                              getattr(args, 'domain', None))
    except DomainUnavailableError as exc:
        print(f'auv-servo: error: {exc}', file=sys.stderr)
        return GRAPH_FAILURE_EXIT
    foxglove = None
    if getattr(args, 'foxglove', False):
        from auv_msgs_util.foxglove_bridge import check_port
        if check_port(args.port):
            raise UserError(check_port(args.port))
        foxglove = (args.host, args.port,
                    check_max_rate(args.foxglove_max_rate, '--foxglove-max-rate'))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)

    def progress(fraction: float) -> None:
        print(f'\r  running {scenario.name}: {100 * fraction:5.1f} %', end='', file=sys.stderr,
              flush=True)

    fleet = f' x {n_vehicles} vehicles (/auv1 ... /auv{n_vehicles})' if n_vehicles > 1 else ''
    print(f'auv-servo run: {scenario.name}{fleet} on {header}', flush=True)
    with StopSignals() as stop:
        try:
            result = run_scenario(scenario, duration_s=args.duration, realtime=args.realtime,
                                  executor=args.executor, record_dir=bag,
                                  progress=progress if sys.stderr.isatty() else None,
                                  should_stop=stop, stop_reason=lambda: stop.name,
                                  domain_id=domain, stall_timeout_s=stall_timeout,
                                  discovery_wait_s=discovery_wait,
                                  shared_domain=visible, vehicles=n_vehicles,
                                  foxglove=foxglove)
        except BagError as exc:   # the bag cannot even be started (e.g. disk already full)
            print(f'auv-servo: error: cannot record: {exc}', file=sys.stderr)
            return EXIT_INCOMPLETE
        except GraphError as exc:
            if sys.stderr.isatty():
                print(file=sys.stderr)
            kept = f' (bag finalised: {bag})' if bag is not None and bag.exists() else ''
            print(f'auv-servo: error: {exc}{kept}', file=sys.stderr)
            return GRAPH_FAILURE_EXIT
        finally:
            if lease is not None:
                lease.release()
        if sys.stderr.isatty():
            print(file=sys.stderr)
        result.metrics['isolation'] = 'visible' if visible else 'private'
        return _report(result, out, bag, stop)


def _report(result: RunResult, out: Path, bag: Path | None, stop: StopSignals) -> int:
    """Write metrics.json, print the table and return the exit status (docs/runs.md)."""
    metrics = result.metrics
    recording = metrics.get('recording')
    try:
        (out / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
    except OSError as exc:
        print(f'auv-servo: error: cannot write {out / "metrics.json"}: '
              f'{exc.strerror or exc}', file=sys.stderr)
        return EXIT_INCOMPLETE
    _print_metrics(metrics)
    if recording is not None and not recording['complete']:
        print(f"auv-servo: error: recording incomplete, run stopped at "
              f"t = {metrics['duration_s']:.3f} s: {recording['error']}; "
              f"metrics: {out / 'metrics.json'}", file=sys.stderr)
        return EXIT_INCOMPLETE
    print(f'metrics: {out / "metrics.json"}' + (f'   bag: {bag}' if bag else ''))
    if metrics['stopped_early']:
        print(f"auv-servo: stopped early by {metrics['stop_reason']} at "
              f"t = {metrics['duration_s']:.3f} s; bag and metrics.json finalised",
              file=sys.stderr)
        return stop.exit_status()
    return 0
