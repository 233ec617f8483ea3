"""``auv-servo --help`` is light: building the parser imports no heavy package.

Every sub-command's arguments live in a light module (``auv_plant_sim.*_args``,
``auv_msgs_util.bag_tools_args``; :data:`auv_plant_sim.cli.COMMANDS`), and the command's
implementation (rclpy, numpy, Dask, ...) is imported only once the command line is parsed, so
``--help`` answers at once. Each check runs in a fresh interpreter: its ``sys.modules`` holds
only what the help needed.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Packages ``auv-servo --help`` and ``auv-servo COMMAND --help`` must not import (top level).
HEAVY = ('dask', 'distributed', 'matplotlib', 'numba', 'rclpy', 'scipy')
#: Also light today (not a promise of the issue, but a regression here slows --help again).
ALSO_NOT = ('numpy', 'pyarrow', 'yaml', 'mcap')

_PROBE = '''
import contextlib, io, json, sys
from auv_plant_sim import cli
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        cli.main({argv!r})
    except SystemExit as exc:
        code = exc.code
    else:
        code = 'returned'
print(json.dumps(dict(code=code, help=out.getvalue(),
                      modules=sorted({{m.split('.')[0] for m in sys.modules}}))))
'''


def _help_imports(argv: list[str]) -> dict:
    proc = subprocess.run([sys.executable, '-c', _PROBE.format(argv=argv)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


@pytest.mark.process
@pytest.mark.parametrize('argv', [['--help'], ['run', '--help'], ['reproduce', '--help'],
                                  ['analyze', '--help'], ['reestimate', '--help'],
                                  ['bag', 'repair', '--help'], ['sweep', '--help'],
                                  ['stability', '--help'], ['tune', '--help'], ['up', '--help']],
                         ids=lambda a: ' '.join(a))
def test_help_imports_no_heavy_package(argv):
    result = _help_imports(argv)
    assert result['code'] == 0 and 'usage: auv-servo' in result['help'], result
    loaded = set(result['modules'])
    assert not loaded & set(HEAVY), sorted(loaded & set(HEAVY))
    assert not loaded & set(ALSO_NOT), sorted(loaded & set(ALSO_NOT))


@pytest.mark.process
def test_top_level_help_lists_every_command_and_run_help_the_shipped_scenarios():
    from auv_plant_sim import cli
    from auv_plant_sim.scenario.files import available_scenarios
    top = _help_imports(['--help'])['help']
    assert all(name in top for name in cli.COMMANDS)
    run = ' '.join(_help_imports(['run', '--help'])['help'].split())
    assert f'shipped: {", ".join(available_scenarios())})' in run


@pytest.mark.pure
def test_light_argument_modules_agree_with_their_implementations():
    from auv_plant_sim.graph import graph
    from auv_plant_sim.paper import ensemble as paper_ensemble
    from auv_plant_sim.paper import robustness as paper_robustness
    from auv_plant_sim.paper import cases, figures
    from auv_plant_sim.paper import args as reproduce_args
    from auv_plant_sim.graph import args as run_args
    # the --cases help lists the names of the cases reproduce builds, in the same order
    assert reproduce_args.PAPER_CASE_NAMES == tuple(cases.PAPER_CASES)
    assert figures.FIGURES is reproduce_args.FIGURES
    # one copy of each default shown in a --help (the heavy modules import it)
    assert graph.STALL_TIMEOUT_S is run_args.STALL_TIMEOUT_S
    assert paper_ensemble.ENSEMBLE_SEEDS is reproduce_args.ENSEMBLE_SEEDS
    assert paper_robustness.ROBUST_WINDOW_S is reproduce_args.ROBUST_WINDOW_S


@pytest.mark.pure
def test_parse_args_imports_the_chosen_command_only_after_parsing(tmp_path):
    from auv_msgs_util import bag_tools
    from auv_plant_sim import cli
    args = cli.parse_args(['bag', 'info', str(tmp_path)])
    assert args._module is bag_tools and args.bag_command == 'info'
