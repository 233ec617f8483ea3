"""The test tiers hold: an untiered test fails collection, a test that uses more than its tier
allows fails (also when it swallows the error), and ``spawn`` stops what a test left running.

Each case runs pytest in a subprocess on a copy of ``tests/conftest.py`` and ``pytest.ini``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]

CASES = '''
import subprocess, sys, time
import pytest

@pytest.mark.pure
def test_pure_ok():
    assert 1 + 1 == 2

@pytest.mark.pure
def test_pure_starts_a_process():
    subprocess.run(['true'])

@pytest.mark.pure
def test_pure_swallows_the_violation():
    try:
        subprocess.run(['true'])
    except Exception:
        pass

@pytest.mark.pure
def test_pure_inits_rclpy():
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    try:
        rclpy.init(context=ctx)
    finally:
        rclpy.try_shutdown(context=ctx)

@pytest.mark.graph
def test_graph_ok(context):
    import rclpy
    rclpy.create_node('tier_probe', context=context).destroy_node()

@pytest.mark.graph
def test_graph_starts_a_process():
    subprocess.run(['true'])

@pytest.mark.process
def test_process_leaves_a_sleeper(spawn, tmp_path_factory):
    p = spawn([sys.executable, '-c', 'import time; print("up", flush=True); time.sleep(600)'],
              stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline() == 'up\\n'
    (tmp_path_factory.getbasetemp() / 'sleeper.pid').write_text(str(p.pid))

@pytest.mark.process
def test_process_failure_shows_stderr(spawn):
    p = spawn([sys.executable, '-c', 'import sys; sys.stderr.write("boom-marker"); sys.exit(3)'])
    assert p.wait(timeout=60) == 0
'''


def _pytest(spawn, where: Path, *args: str) -> tuple[int, str]:
    for name in ('conftest.py', 'process_helpers.py', 'exit_watchdog.py'):
        shutil.copy(ROOT / 'tests' / name, where / name)
    shutil.copy(ROOT / 'pytest.ini', where / 'pytest.ini')
    p = spawn([sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider', '-rf',
               '--basetemp', where / 'base', *args], cwd=where, stdout=subprocess.PIPE,
              stderr=subprocess.STDOUT, text=True)
    out, _ = p.communicate(timeout=300)
    return p.returncode, out


def test_violations_fail_and_spawn_cleans_up(spawn, tmp_path):
    (tmp_path / 'test_cases.py').write_text(CASES)
    code, out = _pytest(spawn, tmp_path)
    assert code == 1, out
    failed = {line.split('::')[1].split()[0] for line in out.splitlines()
              if line.startswith('FAILED ')}
    assert failed == {'test_pure_starts_a_process', 'test_pure_swallows_the_violation',
                      'test_pure_inits_rclpy', 'test_graph_starts_a_process',
                      'test_process_failure_shows_stderr'}, out
    assert 'a `pure` test started a process (true): mark it `process`' in out
    assert 'a `pure` test initialised an rclpy Context: mark it `graph`' in out
    assert 'boom-marker' in out                   # the spawned process's stderr, in the report
    assert 'tiers: pure 4 tests' in out and 'graph 2 tests' in out, out
    pid = int((tmp_path / 'base' / 'sleeper.pid').read_text())
    assert not Path(f'/proc/{pid}').exists() or 'Z' in Path(f'/proc/{pid}/stat').read_text()


def test_a_test_without_exactly_one_tier_fails_collection(spawn, tmp_path):
    (tmp_path / 'test_untiered.py').write_text(
        'import pytest\n\ndef test_none():\n    pass\n\n'
        '@pytest.mark.pure\n@pytest.mark.graph\ndef test_two():\n    pass\n\n'
        '@pytest.mark.pure\ndef test_one():\n    pass\n')
    code, out = _pytest(spawn, tmp_path, '-m', 'pure')
    assert code == pytest.ExitCode.USAGE_ERROR, out
    assert '2 test(s) without exactly one tier marker' in out, out
    assert 'test_untiered.py::test_none: no tier marker' in out
    assert "test_untiered.py::test_two: ['pure', 'graph']" in out or \
        "test_untiered.py::test_two: ['graph', 'pure']" in out, out
