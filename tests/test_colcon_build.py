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
PACKAGES = {'auv_msgs_util': ['record', 'play', 'foxglove_bridge'],
            'auv_plant_sim': ['plant_sim', 'auv-servo'],
            'auv_sonar_servo': ['range_estimator', 'sliding_mode_controller']}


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


@pytest.mark.process
def test_packages_install_where_ros2_run_finds_them(workspace):
    install = workspace / 'install'
    for pkg, executables in PACKAGES.items():
        prefix = install / pkg
        assert (prefix / 'share/ament_index/resource_index/packages' / pkg).is_file()
        assert (prefix / 'share' / pkg / 'package.xml').is_file()
        for exe in executables:
            path = prefix / 'lib' / pkg / exe
            assert path.is_file() and os.access(path, os.X_OK), path
    scenarios = install / 'auv_plant_sim/share/auv_plant_sim/config/scenarios'
    assert (scenarios / 'paper_step.yaml').is_file()
    # the onboard package ships only its nodes' parameter files, no simulation scenarios
    onboard = install / 'auv_sonar_servo/share/auv_sonar_servo/config'
    assert sorted(p.name for p in onboard.iterdir()) == ['range_estimator.yaml',
                                                         'sliding_mode_controller.yaml']
    assert (install / 'auv_plant_sim/share/auv_plant_sim/config/plant_sim.yaml').is_file()


@pytest.mark.process
def test_installed_auv_servo_runs_from_the_install_space(workspace, tmp_path):
    install = workspace / 'install'
    env = dict(os.environ)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join(str(install / p) for p in PACKAGES)
    env['PYTHONPATH'] = os.pathsep.join(
        str(next((install / p / 'lib').glob('python3*')) / 'site-packages') for p in PACKAGES)
    exe = install / 'auv_plant_sim/lib/auv_plant_sim/auv-servo'
    proc = subprocess.run([str(exe), 'run', '--duration', '3', '--no-record',
                           '--out', str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    metrics = json.loads((tmp_path / 'metrics.json').read_text())
    assert metrics['scenario'] == 'paper_step' and metrics['duration_s'] == 3.0


@pytest.mark.pure
def test_config_is_found_next_to_an_installed_copy(tmp_path):
    from auv_plant_sim.scenario.files import config_search_path
    module = tmp_path / 'prefix/lib/python3.11/site-packages/auv_plant_sim/sim/numpy_loop.py'
    path = config_search_path(module, prefixes=os.pathsep.join(['/a', '/b']))
    assert path[0] == tmp_path / 'prefix/share/auv_plant_sim/config'
    assert path[-2:] == [Path('/a/share/auv_plant_sim/config'),
                         Path('/b/share/auv_plant_sim/config')]


def _install_env(install: Path) -> dict:
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        str(next((install / p / 'lib').glob('python3*')) / 'site-packages') for p in PACKAGES)
    return env


@pytest.mark.process
def test_installed_copy_runs_with_only_the_venv_on_ament_prefix_path(workspace, tmp_path):
    # what `. install/setup.bash` followed by the Makefile's AMENT_PREFIX_PATH=.venv gives:
    # the install/ copy of the code is imported but the ament index has no auv_* package
    env = _install_env(workspace / 'install')
    env['AMENT_PREFIX_PATH'] = sys.prefix
    proc = subprocess.run([str(BIN / 'auv-servo'), 'run', '--duration', '1', '--no-record',
                           '--out', str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert json.loads((tmp_path / 'metrics.json').read_text())['scenario'] == 'paper_step'


def _readme_colcon_lines() -> list[str]:
    text = (ROOT / 'README.md').read_text()
    block = text.split('<!-- colcon-env -->')[1].split('<!-- /colcon-env -->')[0]
    lines = [line.split('  #')[0].strip() for line in block.splitlines()]
    return [line for line in lines if line and not line.startswith(('```', 'make colcon'))]


@pytest.mark.process
def test_readme_colcon_shell_serves_ros_tools_and_make_demo(workspace, tmp_path):
    (workspace / '.venv').symlink_to(Path(sys.prefix))
    env = {k: v for k, v in os.environ.items()
           if k not in ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'VIRTUAL_ENV')}
    probe = ('from ament_index_python.packages import get_package_share_directory as share, '
             'get_packages_with_prefixes as pk; import os; p = pk(); '
             "print(len(p), share('auv_sonar_servo'), "
             "os.path.isfile(os.path.join(share('sensor_msgs'), 'msg', 'Range.msg')))")
    script = '\n'.join(['set -e', *_readme_colcon_lines(), f'python -c "{probe}"',
                        f'make --no-print-directory -C {ROOT} demo OUT={tmp_path / "out"}'])
    proc = subprocess.run(['bash', '-c', script], cwd=workspace, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    count, share, has_range = proc.stdout.splitlines()[0].split()
    assert int(count) > 30                       # the wheels' packages, not only our three
    assert share.startswith(str(workspace / 'install'))
    assert has_range == 'True'                   # what `ros2 interface show` reads
    assert (tmp_path / 'out/demo/analysis/metrics.json').is_file()
