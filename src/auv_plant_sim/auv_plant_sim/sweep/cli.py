"""``auv-servo sweep``: the command line (arguments, their validation into a
:class:`~auv_plant_sim.sweep.runner.SweepSpec`, and the run); the engine is
:mod:`auv_plant_sim.sweep.runner`.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import shutil
import sys
from pathlib import Path
from typing import Any, Callable

from auv_msgs_util.errors import UserError
from auv_msgs_util.stop_signals import interrupt_status, interrupted_line
from auv_plant_sim.scenario.overrides import parse_assignment, parse_value
from auv_plant_sim.sweep.runner import SweepSpec, sweep
from auv_plant_sim.sweep.args import VERDICT_EPILOG as VERDICT_EPILOG  # re-exported
from auv_plant_sim.sweep.args import add_arguments as add_arguments  # re-exported
from auv_plant_sim.sweep.memory import batch_malloc


def parse_grid(text: str) -> tuple[str, tuple[Any, ...]]:
    """``SECTION.FIELD=V1,V2,...`` -> (name, values)."""
    name, raw = parse_assignment(text, '--grid')
    values = tuple(parse_value(v.strip(), f'--grid {name}') for v in raw.split(','))
    kinds = {isinstance(v, str) for v in values}
    if len(kinds) > 1:
        raise UserError(f'--grid {name}: values {raw!r} are not allowed: all numbers or all words')
    if len(set(values)) != len(values):
        raise UserError(f'--grid {name}: values {raw!r} are not allowed: each value once')
    return name, values


def parse_random(text: str) -> tuple[str, float, float]:
    """``SECTION.FIELD=LOW:HIGH`` -> (name, low, high)."""
    name, raw = parse_assignment(text, '--random')
    low, colon, high = raw.partition(':')
    try:
        lo, hi = float(low), float(high)
    except ValueError:
        lo = hi = math.nan
    if not colon or not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise UserError(f'--random {name}={raw!r} is not allowed: must be LOW:HIGH with finite '
                         'numbers LOW < HIGH')
    return name, lo, hi


def spec_from_args(args: argparse.Namespace) -> SweepSpec:
    """Validate the command line into a :class:`SweepSpec` (one-line ValueError otherwise)."""
    grid = [parse_grid(g) for g in args.grid or ()]
    rand = [parse_random(r) for r in args.random or ()]
    names = [n for n, _ in grid] + [n for n, _, _ in rand]
    if not names:
        raise UserError('nothing to sweep: give at least one --grid or --random field')
    for fixed, option in (('scenario.duration_s', '--duration'), ('scenario.seed', '--seeds')):
        if fixed in names:
            raise UserError(f'{fixed} cannot be swept: use {option}')
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise UserError(f'{dup[0]} is swept twice: each field in one --grid or --random only')
    if rand and not (args.samples and args.samples >= 1):
        raise UserError('--samples N (>= 1) is needed with --random')
    if args.samples and not rand:
        raise UserError('--samples is not allowed without --random')
    if not (isinstance(args.seeds, int) and args.seeds >= 1):
        raise UserError(f'--seeds = {args.seeds} is not allowed: must be an integer >= 1')
    for opt in ('duration', 'window'):
        v = getattr(args, opt)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise UserError(f'--{opt} = {v} is not allowed: must be > 0 (s)')
    if args.chunk_runs is not None and args.chunk_runs < 1:
        raise UserError(f'--chunk-runs = {args.chunk_runs} is not allowed: must be >= 1')
    return SweepSpec(scenario=str(args.scenario), grid=tuple(grid), random=tuple(rand),
                     samples=int(args.samples or 0), seeds=int(args.seeds),
                     duration_s=args.duration, window_s=float(args.window),
                     chunk_runs=args.chunk_runs)


def analytic_overlay() -> Callable[..., None]:
    """The linear-analysis boundary drawer ``linear_analysis.overlay_boundary``, if installed."""
    try:
        import importlib
        module = importlib.import_module('auv_plant_sim.analysis.linear')
    except ModuleNotFoundError:
        raise UserError('--overlay-analytic is not available: it needs the module '
                         'auv_plant_sim.analysis.linear, which is not installed') from None
    draw = getattr(module, 'overlay_boundary', None)
    if draw is None:
        raise UserError('--overlay-analytic is not available: auv_plant_sim.analysis.linear '
                         'has no overlay_boundary(ax, scenario, x_field, x_values, y_field, '
                         'y_values)')
    return draw


def _program() -> str:
    """How to call ``auv-servo`` again: its name if that is what PATH finds, else its path."""
    me = sys.argv[0] if sys.argv and os.path.basename(sys.argv[0]) == 'auv-servo' else None
    found = shutil.which('auv-servo')
    if me is None or (found is not None and os.path.exists(me)
                      and os.path.samefile(found, me)):
        return 'auv-servo'
    return me


def resume_command(args: argparse.Namespace) -> str:
    """The command line that continues this sweep: the one given, with ``--resume``."""
    argv = list(getattr(args, '_argv', None) or ['sweep', '...', '--out', str(args.out)])
    if '--resume' not in argv:
        argv.append('--resume')
    return shlex.join([_program(), *argv])


def _simulation(sim: dict[str, Any] | None) -> str:
    """`` (compiled engine)``, `` (numpy engine)`` or `` (compiled N, numpy M runs)``."""
    if not sim:
        return ''
    runs = {k: v for k, v in sim['runs'].items() if v}
    if len(runs) == 1:
        return f' ({next(iter(runs))} engine)'
    return ' (' + ', '.join(f'{k} {v}' for k, v in runs.items()) + ' runs)' if runs else ''


def run(args: argparse.Namespace) -> int:
    """``auv-servo sweep``; interrupted (SIGINT, SIGTERM), it closes its engine and prints one
    line naming the ``--resume`` command that continues it (exit 130 / 143)."""
    spec = spec_from_args(args)
    overlay = analytic_overlay() if args.overlay_analytic else None
    batch_malloc()      # this process is the in-process engine's (sweep.memory.batch_malloc)
    try:
        summary = sweep(spec, args.out, workers=args.workers, scheduler=args.scheduler,
                        resume=args.resume, progress=sys.stderr.isatty(), overlay=overlay,
                        jobs=args.jobs,
                        note=lambda line: print(f'auv-servo sweep: {line}', file=sys.stderr))
    except KeyboardInterrupt as exc:    # SIGTERM too (stop_signals.Terminated)
        line = interrupted_line('auv-servo sweep', exc)
        if (Path(args.out) / 'spec.json').is_file():    # the sweep has started: resumable
            line += f'; finished chunks are kept, continue with: {resume_command(args)}'
        print(line, file=sys.stderr)
        return interrupt_status(exc)
    rate = summary['vehicle_steps_per_s']
    print(f"{summary['runs']} runs ({summary['points']} points x {summary['seeds']} seeds, "
          f"{summary['runs_resumed']} resumed) on {summary['engine']['kind']}"
          f"{_simulation(summary['engine'].get('simulation'))} in "
          f"{summary['wall_time_s']:.1f} s" + (f', {rate:.3g} vehicle-steps/s' if rate else ''))
    print(f"stable {summary['fraction_stable']:.0%}, unstable {summary['fraction_unstable']:.0%}"
          f", undetermined {summary['fraction_undetermined']:.0%}, "
          f"settled {summary['fraction_settled']:.0%}; tables and plots in {args.out}")
    warning = undetermined_warning(summary)
    if warning:
        print(warning, file=sys.stderr)
    return 0


def undetermined_warning(summary: dict[str, Any]) -> str | None:
    """One line for a sweep with undetermined runs (None when every run is decided), naming
    a ``--duration`` (and, if the oscillation is slower than the window, a ``--window``) that
    should decide them."""
    und = summary.get('undetermined')
    if not und:
        return None
    window = float(summary['spec']['window_s'])
    duration = und['suggest_duration_s'] or 2.0 * float(summary['duration_s'])
    wider = und['suggest_window_s']
    hint = f'--duration {duration:g}' + (f' --window {wider:g}' if wider and wider > window
                                         else '')
    return (f"warning: {und['runs']} of {summary['runs']} runs ({und['points']} of "
            f"{summary['points']} points) are undetermined: {summary['duration_s']:g} s is too "
            f"short to call them stable or unstable (their late oscillation is above the noise "
            f"floor but still decaying, or too slow for the {window:g} s window, or the run is "
            f"shorter than the verdict's windows); rerun into another --out with {hint} (s) "
            f"or longer")
