"""Package boundaries: the onboard package auv_sonar_servo runs without the simulation side.

auv_sonar_servo (estimator, controller, their pure cores and the two nodes) is what a vehicle
deploys; auv_plant_sim (plant, sonar model, closed-loop simulation and every tool, the
``auv-servo`` command) depends on it, never the other way round.
"""

from __future__ import annotations

import ast
import json
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import auv_sonar_servo

ROOT = Path(__file__).resolve().parents[1]
ONBOARD = ROOT / 'src/auv_sonar_servo'
NODES = {'auv_sonar_servo.range_estimator_node', 'auv_sonar_servo.sliding_mode_controller_node'}
MODULES = sorted(f'auv_sonar_servo.{m.name}'
                 for m in pkgutil.iter_modules(auv_sonar_servo.__path__))
PURE_CORES = [m for m in MODULES if m not in NODES]

# a finder that refuses the simulation package, installed before anything is imported
_BLOCK = '''
import importlib.abc, json, sys
class _NoSim(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == 'auv_plant_sim' or name.startswith('auv_plant_sim.'):
            raise ImportError(f'{name} is not available onboard')
        return None
sys.meta_path.insert(0, _NoSim())
'''


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', _BLOCK + code], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)


@pytest.mark.process
def test_every_onboard_module_imports_without_the_simulation_package():
    assert NODES < set(MODULES) and 'auv_sonar_servo.sliding_mode' in MODULES
    proc = _run(f'''
import importlib
for name in {MODULES!r}:
    importlib.import_module(name)
try:
    import auv_plant_sim.sim.numpy_loop
except ImportError:
    pass
else:
    raise SystemExit('the blocking finder let auv_plant_sim through')
print(json.dumps(sorted(m for m in sys.modules if m.startswith('auv_'))))
''')
    assert proc.returncode == 0, proc.stderr[-3000:]
    loaded = json.loads(proc.stdout.splitlines()[-1])
    assert not [m for m in loaded if m.startswith('auv_plant_sim')]


@pytest.mark.pure
def test_onboard_package_metadata_does_not_name_the_simulation_package():
    for name in ('package.xml', 'setup.py', 'setup.cfg'):
        assert 'auv_plant_sim' not in (ONBOARD / name).read_text(), name


@pytest.mark.pure
def test_onboard_sources_do_not_import_the_simulation_package():
    for path in sorted((ONBOARD / 'auv_sonar_servo').glob('*.py')):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ''] if isinstance(node, ast.ImportFrom) else [])
            assert not [n for n in names if n.split('.')[0] == 'auv_plant_sim'], path.name


@pytest.mark.process
def test_pure_cores_do_not_import_rclpy():
    assert PURE_CORES
    for name in PURE_CORES:   # one fresh process each: a module's own imports only
        proc = _run(f'''
import importlib
importlib.import_module({name!r})
print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_parser',
                                                                      'auv_plant_sim'))))
''')
        assert proc.returncode == 0, (name, proc.stderr[-3000:])
        assert json.loads(proc.stdout.splitlines()[-1]) == [], name
