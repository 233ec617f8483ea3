"""``auv-servo``: the project's command line (run the graph, reproduce the paper, work on bags).

Each sub-command has an arguments module exposing ``add_arguments(parser)`` and an
implementation module exposing ``run(args) -> int``; this file only dispatches. The arguments
modules are light (standard library and constants), so building the parser (``--help``) imports
none of numpy, rclpy, scipy, Dask, numba, matplotlib; :func:`parse_args` imports the chosen
command's implementation once the command line is parsed.

User errors (bad scenario, unreadable bag, invalid parameter, an existing bag without
``--overwrite``: a
:class:`~auv_msgs_util.errors.UserError`, or an OSError on a named file) print one line
``auv-servo: error: ...`` and exit 2, never a traceback; any other exception is a bug and
shows its traceback. An incomplete recording (disk full)
exits 1, a job stopped early by SIGINT / SIGTERM after finalising its outputs 130 / 143
(:mod:`auv_msgs_util.stop_signals`, docs/failure_behaviour.md, "Exit statuses"); any other
command interrupted prints one line ``auv-servo COMMAND: interrupted`` and exits 130 (SIGTERM: 143).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from typing import Sequence

from auv_msgs_util.errors import UserError, one_line
from auv_msgs_util.stop_signals import interrupt_status, interrupted_line

# sub-command -> (arguments module, implementation module, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    'run': ('auv_plant_sim.graph.args', 'auv_plant_sim.graph.cli',
            'run the node graph on a scenario (sim time by default), record a bag, print metrics'),
    'up': ('auv_plant_sim.graph.up_args', 'auv_plant_sim.graph.up',
           'start the node graph as separate processes (as sim.launch.py) until Ctrl-C or '
           '--duration'),
    'reproduce': ('auv_plant_sim.paper.args', 'auv_plant_sim.paper.reproduce',
                  "reproduce the paper's Figures 3-10 from the pure cores (PNG + summary.json)"),
    'analyze': ('auv_plant_sim.analysis.args', 'auv_plant_sim.analysis.cli',
                'metrics and plots from a recorded bag, optionally compared with others'),
    'reestimate': ('auv_plant_sim.analysis.reestimate_args', 'auv_plant_sim.analysis.reestimate',
                   'rerun the range estimator over a bag with other tunings, write a new bag'),
    'bag': ('auv_msgs_util.bag_tools_args', 'auv_msgs_util.bag_tools',
            'bag utilities: info, repair'),
    'tune': ('auv_plant_sim.tune.args', 'auv_plant_sim.tune.cli',
             'recommend robust gains over the plant uncertainty: search, held-out check, '
             'ROS 2 params files'),
    'sweep': ('auv_plant_sim.sweep.args', 'auv_plant_sim.sweep.cli',
              'Monte-Carlo stability and performance maps over scenario fields x seeds'),
    'stability': ('auv_plant_sim.analysis.stability_args', 'auv_plant_sim.analysis.stability',
                  'critical thruster lag of the linearised loop over a k x q grid '
                  '(+ sweep overlay)'),
}


__all__ = ['UserError', 'build_parser', 'main', 'parse_args', 'run_args']


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with one sub-parser per available sub-command."""
    parser = argparse.ArgumentParser(
        prog='auv-servo',
        description='Sliding-mode acoustic servoing for an AUV (ROS 2 Jazzy): run the node '
                    'graph, reproduce the paper, record and analyse MCAP bags.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name, (arguments_name, module_name, help_text) in COMMANDS.items():
        try:
            arguments = importlib.import_module(arguments_name)
            installed = importlib.util.find_spec(module_name) is not None
        except ModuleNotFoundError as exc:
            if exc.name and (arguments_name.startswith(exc.name)
                             or module_name.startswith(exc.name)):
                continue  # sub-command not installed in this build
            raise
        if not installed:
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        arguments.add_arguments(p)
        p.set_defaults(_module_name=module_name)
    return parser


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The parsed command line (``sys.argv[1:]`` by default); ``_argv`` keeps the tokens and
    ``_module`` is the command's implementation module, imported here (after ``--help``)."""
    args = build_parser().parse_args(argv)
    args._argv = list(sys.argv[1:] if argv is None else argv)
    args._module = importlib.import_module(args._module_name)
    return args


def run_args(args: argparse.Namespace) -> int:
    """Run the parsed command; its exit status."""
    try:
        return int(args._module.run(args) or 0)
    except UserError as exc:
        print(f'auv-servo: error: {one_line(exc)}', file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.filename is None:        # not about a file the user named: a bug
            raise
        print(f'auv-servo: error: {exc.filename}: {exc.strerror or one_line(exc)}',
              file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:    # SIGINT, or SIGTERM (stop_signals.Terminated)
        print(interrupted_line(f'auv-servo {args.command}', exc), file=sys.stderr)
        return interrupt_status(exc)


def main(argv: Sequence[str] | None = None) -> int:
    """``auv-servo`` (the console script enters through :func:`auv_plant_sim.entry.auv_servo`,
    which also stops cleanly on an interrupt while the modules import)."""
    return run_args(parse_args(argv))


if __name__ == '__main__':
    sys.exit(main())
