"""Interrupts of the console scripts: one line, status 130 (SIGINT) / 143 (SIGTERM), never a
traceback, whenever the signal arrives (while the modules import, during the run, while a Dask
LocalCluster computes a sweep, which then names its ``--resume`` command)."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

BIN = Path(sys.executable).parent
ENV = dict(os.environ, PATH=f'{BIN}{os.pathsep}{os.environ.get("PATH", "")}')
SWEEP = ['sweep', '--grid', 'plant.tau=0,0.2,0.4,0.6', '--seeds', '4', '--duration', '40',
         '--window', '10', '--chunk-runs', '2']


def _caught(pid: int) -> int:
    """The signals process ``pid`` catches (``SigCgt`` of /proc/PID/status), 0 once gone."""
    try:
        text = Path(f'/proc/{pid}/status').read_text()
    except OSError:
        return 0
    return int(re.search(r'^SigCgt:\s*([0-9a-f]+)', text, re.M).group(1), 16)


def _wait_caught(proc, sig: int, timeout_s: float = 60.0) -> None:
    """Wait (bounded) until ``proc`` catches ``sig``: before the interpreter installs its
    SIGINT handler the signal's default action ends the process, which no program can
    prevent; SIGTERM is caught from the entry's first line on (auv_msgs_util.entry)."""
    deadline = time.monotonic() + timeout_s
    while not _caught(proc.pid) & (1 << (sig - 1)):
        assert proc.poll() is None, proc.stderr_text()
        assert time.monotonic() < deadline, f'{proc.args} never caught signal {sig}'
        time.sleep(0.001)


def _send_at(proc, sig: int, point: str | float) -> None:
    """Send ``sig`` to ``proc``'s process group (as a terminal does) at ``point``: 'entry' as
    soon as the console-script entry has its handlers, or so many seconds after the start
    (once the interpreter runs)."""
    t0 = time.monotonic()
    if point == 'entry':
        _wait_caught(proc, signal.SIGTERM)
    else:
        _wait_caught(proc, signal.SIGINT)
        time.sleep(max(0.0, t0 + float(point) - time.monotonic()))
    os.killpg(proc.pid, sig)


#: A node's own INFO / WARN log line (rclpy logging), which a run prints before any signal.
ROS_LOG = re.compile(r'\[(INFO|WARN)\] \[\d+\.\d+\] \[[^\]]+\]: ')


def _one_line(proc, status: int, pattern: str) -> str:
    """Assert: exit ``status``, no traceback, stderr is one line matching ``pattern`` (besides
    the nodes' INFO / WARN log lines of a run the signal found started)."""
    code = proc.wait(timeout=120)
    err = proc.stderr_text(None)
    assert code == status, err
    assert 'Traceback' not in err, err
    lines = [line for line in err.strip().splitlines() if not ROS_LOG.match(line)]
    assert len(lines) == 1 and re.fullmatch(pattern, lines[0]), err
    return lines[0]


@pytest.mark.process
@pytest.mark.parametrize('point', ['entry', 0.2, 0.5, 1.0])
def test_sigint_while_auv_servo_run_starts_ends_with_one_line(tmp_path, spawn, point):
    proc = spawn([BIN / 'auv-servo', 'run', '--out', tmp_path / 'run', '--duration', '60'],
                 env=ENV)
    _send_at(proc, signal.SIGINT, point)
    # interrupted while importing / preparing, or the run stopped early and finalised its bag
    _one_line(proc, 130, r'auv-servo( run)?: (interrupted|stopped early by SIGINT .*)')


@pytest.mark.process
@pytest.mark.parametrize('point', ['entry', 0.5])
def test_sigterm_while_auv_servo_starts_ends_with_one_line(tmp_path, spawn, point):
    proc = spawn([BIN / 'auv-servo', 'run', '--out', tmp_path / 'run', '--duration', '60'],
                 env=ENV)
    _send_at(proc, signal.SIGTERM, point)
    _one_line(proc, 143, r'auv-servo( run)?: (interrupted by SIGTERM|stopped early by SIGTERM .*)')


@pytest.mark.process
@pytest.mark.parametrize('exe', ['range_estimator', 'sliding_mode_controller', 'plant_sim',
                                 'record', 'play', 'foxglove_bridge'])
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_an_interrupt_while_a_node_executable_imports_ends_with_one_line(spawn, exe, sig):
    proc = spawn([BIN / exe], env=ENV)
    _send_at(proc, sig, 'entry')
    _one_line(proc, 128 + sig, rf'{exe}: interrupted( by SIGTERM)?')


def _chunks(out: Path) -> list[Path]:
    return sorted((out / 'chunks').glob('chunk_*.parquet')) if (out / 'chunks').is_dir() else []


def _sweep_until_a_chunk(spawn, out: Path) -> object:
    proc = spawn([BIN / 'auv-servo', *SWEEP, '--workers', '2', '--out', out], env=ENV)
    deadline = time.monotonic() + 180
    while not _chunks(out):          # the cluster runs: a first chunk is written
        assert proc.poll() is None, proc.stderr_text()
        assert time.monotonic() < deadline, 'no chunk written'
        time.sleep(0.05)
    return proc


@pytest.mark.process
@pytest.mark.parametrize('sig, group', [(signal.SIGINT, True), (signal.SIGTERM, False)])
def test_an_interrupted_dask_sweep_names_its_resume_command_which_completes_it(
        tmp_path, spawn, sig, group):
    # Ctrl-C reaches the whole process group (workers too); `timeout` sends SIGTERM to one pid
    out = tmp_path / 'sweep'
    proc = _sweep_until_a_chunk(spawn, out)
    (os.killpg if group else os.kill)(proc.pid, sig)
    line = _one_line(proc, 128 + sig, r'auv-servo sweep: interrupted( by SIGTERM)?; .*--resume')
    assert not (out / 'summary.json').exists()
    kept = sum(pq.read_metadata(c).num_rows for c in _chunks(out))
    command = shlex.split(line.split('continue with: ', 1)[1])
    assert command[-1] == '--resume' and command[1:-1] == [*SWEEP, '--workers', '2',
                                                           '--out', str(out)]
    again = spawn(command, env=ENV)
    assert again.wait(timeout=300) == 0, again.stderr_text()
    assert 'Traceback' not in again.stderr_text(None)
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['runs'] == 16 and summary['runs_resumed'] == kept > 0


@pytest.mark.process
@pytest.mark.parametrize('sig, group, point', [(signal.SIGTERM, False, 0.4),
                                               (signal.SIGTERM, False, 0.8),
                                               (signal.SIGINT, True, 0.6),
                                               (signal.SIGINT, True, 1.2)])
def test_an_interrupt_while_a_jobs_pool_starts_ends_with_one_line(tmp_path, spawn, sig, group,
                                                                   point):
    # 8 compiled chunks of 1000 runs (4.8e7 vehicle-steps) on the --jobs pool: the signal
    # arrives while its fork server loads the compiled loop and this process imports the
    # tables' and plots' libraries, or as the first chunks run (to the command's pid alone, as
    # `timeout` sends it, or to the group, as Ctrl-C does)
    out = tmp_path / 'sweep'
    proc = spawn([BIN / 'auv-servo', 'sweep', '--grid', 'controller.phi=0.2,0.4', '--seeds',
                  '4000', '--duration', '60', '--chunk-runs', '1000', '--jobs', '2',
                  '--out', out], env=ENV)
    _wait_caught(proc, signal.SIGINT)
    time.sleep(point)
    (os.killpg if group else os.kill)(proc.pid, sig)
    _one_line(proc, 128 + sig, r'auv-servo( sweep)?: interrupted( by SIGTERM)?(; .*--resume)?')


SWALLOWED = '''
import os, signal, sys, time, weakref
from auv_msgs_util.stop_signals import Terminated, install_interrupt_handlers
if sys.argv[1] == 'installed':
    install_interrupt_handlers()
else:           # the handlers alone, as before: the interrupt is lost in the callback
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, lambda s, f: (_ for _ in ()).throw(Terminated()))
SIG = getattr(signal, sys.argv[2])


def callback(ref):      # the signal arrives while a weakref callback runs
    os.kill(os.getpid(), SIG)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.2:
        pass


class Held:
    pass


held = Held()
ref = weakref.ref(held, callback)
try:
    del held
    for _ in range(200):
        time.sleep(0.001)
    print('finished')
except KeyboardInterrupt as exc:
    print(type(exc).__name__)
'''


@pytest.mark.process
@pytest.mark.parametrize('sig, name', [('SIGTERM', 'Terminated'),
                                       ('SIGINT', 'KeyboardInterrupt')])
def test_an_interrupt_raised_inside_a_callback_reaches_the_command(sig, name):
    import subprocess
    run = [sys.executable, '-c', SWALLOWED]
    got = subprocess.run(run + ['installed', sig], capture_output=True, text=True, timeout=60)
    assert got.stdout.split() == [name] and 'Exception ignored' not in got.stderr, got.stderr
    # the check could fail: without the hook Python prints "Exception ignored" and goes on
    lost = subprocess.run(run + ['bare', sig], capture_output=True, text=True, timeout=60)
    assert lost.stdout.split() == ['finished'] and 'Exception ignored' in lost.stderr
