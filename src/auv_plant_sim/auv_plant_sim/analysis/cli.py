"""``auv-servo analyze``: metrics and plots from recorded rosbag2 MCAP bags.

:func:`analyze_bag` decodes each bag (:mod:`auv_plant_sim.analysis.series`: validating scan,
CDR fields decoded directly), computes its metrics (:mod:`auv_plant_sim.analysis.metrics`,
``DIR/metrics.json``, one entry per bag) and draws the plots
(:mod:`auv_plant_sim.analysis.plots`, ``DIR/*.png``). ``--compare`` overlays further bags.

Vehicles: a bag of ``auv-servo run --vehicles N`` gives one section per vehicle (``/auv1``,
...), and ``--namespace`` selects one.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path, PurePath
from typing import Any, Iterable, Sequence

from auv_msgs_util.bag_common import BagError
from auv_plant_sim.metrics.schema import LATE_WINDOW_S
from auv_plant_sim.metrics.step import format_settling, segment_table
from auv_plant_sim.analysis.args import add_arguments
from auv_plant_sim.analysis.metrics import compute_metrics, derive_setpoint
from auv_plant_sim.analysis.plots import write_plots
from auv_plant_sim.analysis.series import AnalysisError, load_fleet, load_series
from auv_sonar_servo.return_counts import describe_counts

__all__ = ['analyze_bag', 'add_arguments', 'bag_labels', 'run']


def _sonar_counts(sonar: dict[str, Any]) -> str:
    """The sonar counts line: the estimator's per-return statuses in the bag, counted as
    ``auv-servo run`` and ``reestimate`` count them, beside the returns the bag holds."""
    in_bag = (f"{sonar['returns_in_bag']} /sonar/range returns in the bag, non-finite "
              f"{sonar['invalid_nonfinite']}")
    if sonar.get('returns') is None:       # a bag without range_estimator/return_status
        return (f"{sonar['accepted']}/{sonar['rejected']}/{sonar['invalid']} of "
                f"{in_bag} ({sonar['counts_source']})")
    return (describe_counts(sonar, f"returns the estimator took in (its statuses on "
                                   f"{sonar['counts_source']})") + f'; {in_bag}')


def _run_parts(path: str | os.PathLike[str]) -> tuple[str, ...]:
    # the run folder of a bag: DIR of DIR/bag (auv-servo run) or DIR/bag/FILE.mcap, else the
    # bag (folder or .mcap file) itself; components without the root
    parts = PurePath(os.fspath(path)).parts
    parts = parts[1:] if parts and PurePath(parts[0]).anchor == parts[0] else parts
    if len(parts) > 2 and parts[-1].endswith('.mcap') and parts[-2] == 'bag':
        parts = parts[:-1]
    if len(parts) > 1 and parts[-1] == 'bag':
        parts = parts[:-1]
    return tuple(parts) or ('bag',)


def bag_labels(paths: Sequence[str | os.PathLike[str]]) -> list[str]:
    """Labels of compared bags: the run folder's name (``DIR`` of ``DIR/bag``), or the shortest
    path suffix that tells it apart from the others' (``x/run``, ``y/run``); the same bag given
    twice gets ``(2)``, ``(3)``, ..."""
    runs = [_run_parts(p) for p in paths]
    labels = []
    for parts in runs:
        k = 1
        while k < len(parts) and any(o != parts and o[-k:] == parts[-k:] for o in runs):
            k += 1
        labels.append('/'.join(parts[-k:]))
    seen: dict[str, int] = {}
    out = []
    for label in labels:
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f'{label} ({seen[label]})')
    return out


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
    paths = [path, *compare]
    labels = bag_labels(paths)
    for i, p in enumerate(paths):
        if namespace is None:
            series = list(load_fleet(p, progress=progress).values())
        else:
            series = [load_series(p, progress=progress, namespace=namespace)]
        for s in series:
            if len(paths) > 1:    # compared bags: each named by its run (s.name: bag [ns])
                s.name = labels[i] + s.name[len(Path(p).name):]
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
        plots = write_plots(runs, out)
        doc = {'bags': [m for _, m in runs], 'plots': [p.name for p in plots]}
        (out / 'metrics.json').write_text(json.dumps(doc, indent=2) + '\n')
    return result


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
            (f'steady-state error (last {LATE_WINDOW_S:g} s)',
             _fmt(m.get('steady_state_error_m'), ' m', '+.4f')),
            ('overshoot', _fmt(m.get('overshoot_m'), ' m')),
            ('settling time', format_settling(m) if 'settling_band_m' in m else '-'),
            ('IAE', _fmt(m.get('iae_m_s'), ' m s', '.3f')),
            ('late propeller std', _fmt(m.get('late_propeller_std_rad_s'), ' rad/s', '.2f')),
            ('propeller total variation', _fmt(m.get('propeller_tv_rad_s'),
                                               ' rad/s', '.0f')),
            ('time in saturation', _fmt(m.get('saturation_fraction'), '', '.3f')),
            ('closest approach (true range)', _fmt(m.get('min_range_m'), ' m', '.3f')),
            ('estimator position RMSE', _fmt(m.get('estimate_rmse_m'), ' m')),
            ('estimator largest position error', _fmt(m.get('estimate_max_abs_error_m'), ' m')),
            ('estimator velocity RMSE', _fmt(est.get('velocity_rmse_m_s'), ' m/s')),
            ('sonar accepted/rejected/invalid', _sonar_counts(sonar)),
            ('failsafe time', f"{_fmt(m['failsafe_time_s'], ' s', '.2f')} "
                              f"({m['failsafe_source']})"),
        ]
        if 'thruster_tau_estimate_s' in m:
            rows.append(('thruster lag estimate (final)',
                         f"{_fmt(m['thruster_tau_estimate_s'], ' s', '.3f')} (log spread "
                         f"{_fmt(m['thruster_tau_log_spread'], '', '.3f')})"))
        width = max(len(k) for k, _ in rows)
        for k, v in rows:
            print(f'{k:<{width}}  {v}')
        if len(m.get('segments') or ()) > 1:   # overshoot: the largest, IAE: the sum
            print(segment_table(m['segments']))
        print()
    print(f'metrics: {out / "metrics.json"}   plots: ' + ', '.join(doc['plots']))
    return 0
