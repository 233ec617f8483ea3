"""``auv-servo tune``: the command line (arguments validated into a
:class:`~auv_plant_sim.tune.search.TuneSpec`, the run, what it prints); the search is
:mod:`auv_plant_sim.tune.study`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from auv_msgs_util.errors import UserError
from auv_msgs_util.stop_signals import interrupt_status, interrupted_line
from auv_plant_sim.sweep.cli import resume_command
from auv_plant_sim.sweep.memory import batch_malloc
from auv_plant_sim.tune.args import add_arguments as add_arguments  # re-exported
from auv_plant_sim.tune.search import TuneSpec, parse_range
from auv_plant_sim.tune.study import run_tune

#: Plant samples of the search by default (with --uncertain).
DEFAULT_SAMPLES = 16
#: Exit status when no trial is feasible (report.json and the plots are written).
NO_FEASIBLE_EXIT = 1


def spec_from_args(args: argparse.Namespace) -> TuneSpec:
    """Validate the command line's form into a :class:`TuneSpec` (the fields and ranges are
    checked against the scenario by :func:`~auv_plant_sim.tune.search.validate`)."""
    tune = tuple(parse_range(t, '--tune', allow_log=True) for t in args.tune or ())
    uncertain = tuple(parse_range(u, '--uncertain', allow_log=False)[:3]
                      for u in args.uncertain or ())
    samples = args.samples if args.samples is not None else (DEFAULT_SAMPLES if uncertain
                                                             else 1)
    held = args.held_out_samples if uncertain else 1
    if not uncertain and args.samples is not None and args.samples != 1:
        raise UserError('--samples is not allowed without --uncertain (the nominal plant is '
                        'one sample)')
    return TuneSpec(scenario=str(args.scenario), tune=tune, uncertain=uncertain,
                    objective=str(args.objective), trials=args.trials, seeds=args.seeds,
                    samples=samples, duration_s=float(args.duration),
                    window_s=float(args.window), max_propeller_std=args.max_propeller_std,
                    max_saturation=args.max_saturation, sampler=str(args.sampler),
                    seed=args.seed, batch=args.batch, held_out_samples=held,
                    held_out_seeds=args.held_out_seeds)


def _row(label: str, s: dict[str, Any] | None) -> str:
    if s is None:
        return f'{label:<9} -'
    return (f"{label:<9} objective {s['objective']:.4g}, stable {s['fraction_stable']:.0%}, "
            f"IAE {s['iae_m_s']:.3f} m s, settling {s['settling_time_s']:.1f} s, "
            f"late propeller std {s['late_propeller_std_rad_s']:.2f} rad/s, "
            f"saturated {s['saturation_fraction']:.1%} of the control ticks")


def _compile_note(spec: TuneSpec) -> None:
    # before a first compiled run: the loop is compiled once per installation (about 20 s)
    from auv_plant_sim.scenario.model import load_scenario
    from auv_plant_sim.sim.cache import compile_note
    from auv_plant_sim.sim.engine import engine_for
    from auv_plant_sim.sweep.chunk import METRIC_HISTORIES
    base = load_scenario(spec.scenario)
    if engine_for(base, (spec.seeds, spec.samples), METRIC_HISTORIES)[0] == 'compiled' and (
            line := compile_note()) is not None:
        print(f'auv-servo tune: {line}', file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    """``auv-servo tune``; interrupted (SIGINT, SIGTERM) once its study exists, it prints one
    line naming the ``--resume`` command that continues it (exit 130 / 143)."""
    spec = spec_from_args(args)
    out = Path(args.out)
    started = []
    if not args.scheduler:      # (a Dask cluster's workers have their own cache)
        _compile_note(spec)
    batch_malloc()
    try:
        report = run_tune(spec, out, resume=args.resume, workers=args.workers,
                          scheduler=args.scheduler, jobs=args.jobs,
                          progress=sys.stderr.isatty(), graph=not args.no_graph_check,
                          on_start=lambda: started.append(True))
    except KeyboardInterrupt as exc:    # SIGTERM too (stop_signals.Terminated)
        line = interrupted_line('auv-servo tune', exc)
        if started:
            line += f'; finished trials are kept, continue with: {resume_command(args)}'
        print(line, file=sys.stderr)
        return interrupt_status(exc)
    held = report['held_out']
    print(f"{report['search']['trials']} trials ({report['search']['feasible_trials']} "
          f"feasible) on {spec.samples} samples x {spec.seeds} seeds in "
          f"{report['search']['wall_time_s']:.1f} s; held out: {held['samples']} samples x "
          f"{held['seeds']} seeds")
    print(_row('defaults', report['baseline']))
    print(_row('pick', report['tuned']))
    if report['pick'] is None:
        print('auv-servo: error: no trial is feasible (stable on every run, outside '
              'min_standoff, within the limits given); widen the --tune ranges or add '
              f'--trials; report: {out}',
              file=sys.stderr)
        return NO_FEASIBLE_EXIT
    print('pick: ' + ', '.join(f'{n} = {v:g}' for n, v in report['pick'].items())
          + f" (trial {report['pick_trial']}); params and report in {out}")
    return 0
