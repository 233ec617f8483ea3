"""`colcon build` of the three ament_python packages, and the installed executables run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
PACKAGES = {'auv_msgs_util': ['record', 'play'], 'auv_plant_sim': ['plant_sim'],
            'auv_sonar_servo': ['range_estimator', 'sliding_mode_controller', 'auv-servo']}


@pytest.fixture(scope='module')
def workspace(tmp_path_factory):
    ws = tmp_path_factory.mktemp('colcon_ws')
    shutil.copytree(ROOT / 'src', ws / 'src', symlinks=True)
    shutil.copytree(ROOT / 'config', ws / 'config')
    shutil.copy(ROOT / 'colcon.meta', ws / 'colcon.meta')
    env = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ["PATH"]}')
    proc = subprocess.run([str(BIN / 'colcon'), 'build', '--base-paths', 'src'], cwd=ws,
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return ws


def test_packages_install_where_ros2_run_finds_them(workspace):
    install = workspace / 'install'
    for pkg, executables in PACKAGES.items():
        prefix = install / pkg
        assert (prefix / 'share/ament_index/resource_index/packages' / pkg).is_file()
        assert (prefix / 'share' / pkg / 'package.xml').is_file()
        for exe in executables:
            path = prefix / 'lib' / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), path
    scenarios = install / 'auv_sonar_servo/share/auv_sonar_servo/config/scenarios'
    assert (scenarios / 'paper_step.yaml').is_file()
    assert (install / 'auv_plant_sim/share/auv_plant_sim/config/plant_sim.yaml').is_file()


def test_installed_auv_servo_runs_from_the_install_space(workspace, tmp_path):
    install = workspace / 'install'
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(str(install / p) for p in PACKAGES)
    env['PYTHONPATH'] = os.pathsep.join(
        str(next((install / p / 'lib').glob('python3*')) / 'site-packages') for p in PACKAGES)
    exe = install / 'auv_sonar_servo/lib/auv_sonar_servo/auv-servo'
    proc = subprocess.run([str(exe), 'run', '--duration', '3', '--no-record',
                           '--out', str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['scenario'] == 'paper_step' and metrics['duration_s'] == 3.0
