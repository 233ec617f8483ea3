"""The exit watchdog (tests/exit_watchdog.py): a process that hangs after its work is killed
with its stacks shown; one that exits is left alone and the watchdog ends with it."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

import exit_watchdog

pytestmark = pytest.mark.process

HERE = Path(__file__).parent
_CHILD = '''
import sys, threading, time
sys.path.insert(0, {here!r})
import exit_watchdog
watchdog = exit_watchdog.start(grace_s=1.0)
print(watchdog.pid, flush=True)
if {hang}:
    threading.Thread(target=time.sleep, args=(600,)).start()   # a non-daemon thread: exit waits
'''


def _run(hang: bool) -> tuple[subprocess.CompletedProcess[str], int]:
    # bounded: a watchdog that never fires (or fires far past its 1 s) fails on the timeout
    done = subprocess.run([sys.executable, '-c', _CHILD.format(here=str(HERE), hang=hang)],
                          capture_output=True, text=True, timeout=150)
    return done, int(done.stdout.split()[0])


def _gone(pid: int, within_s: float) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        if not exit_watchdog.is_alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_a_process_hanging_at_exit_is_killed_with_its_stacks_shown():
    done, watchdog = _run(hang=True)
    assert done.returncode == -9, done.stderr
    assert 'did not exit within 1 s after the session ended' in done.stderr
    assert 'exit watchdog: killing ' in done.stderr
    assert _gone(watchdog, 10.0)


def test_a_process_that_exits_is_left_alone_and_the_watchdog_ends_too():
    done, watchdog = _run(hang=False)
    assert done.returncode == 0 and 'exit watchdog' not in done.stderr, done.stderr
    assert _gone(watchdog, 5.0)
