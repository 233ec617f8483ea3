"""A bound on the test process's exit, so a hang after the last test fails fast with the
stacks that show where, instead of holding CI until its time limit.

Once (in CI, 1 of 3 runs beside other work) the suite printed its summary and the process then
never exited: ``make test`` was killed at CI's 5,400 s limit. Python daemon threads cannot see
a hang in native static destructors (DDS participants torn down at ``exit``), so the watchdog
is a separate small process (this file run as a script): it polls the test process, and if
that is still alive ``grace_s`` after the session ended it writes every thread's native stack
(``gdb``, where installed) to stderr and kills the test process, which then exits non-zero.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time


def is_alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, exited but not yet reaped, has exited)."""
    try:
        with open(f'/proc/{pid}/stat') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def start(grace_s: float = 120.0) -> subprocess.Popen[bytes]:
    """Watch this process from a new session (a Ctrl-C to the test run does not reach it; it
    ends by itself as soon as this process is gone)."""
    return subprocess.Popen([sys.executable, __file__, str(os.getpid()), str(grace_s)],
                            stdin=subprocess.DEVNULL, start_new_session=True)


def _watch(pid: int, grace_s: float) -> None:
    end = time.monotonic() + grace_s
    while time.monotonic() < end:
        if not is_alive(pid):
            return
        time.sleep(0.2)
    err = sys.stderr
    err.write(f'\nexit watchdog: the test process {pid} did not exit within {grace_s:.0f} s '
              'after the session ended; its threads:\n')
    err.flush()
    if shutil.which('gdb'):
        subprocess.run(['gdb', '-p', str(pid), '-batch', '-ex', 'thread apply all bt 30'],
                       stdout=err, stderr=subprocess.STDOUT, timeout=120)
    else:
        err.write('(gdb not installed: no stacks)\n')
    err.write(f'exit watchdog: killing {pid}\n')
    err.flush()
    os.kill(pid, signal.SIGKILL)


if __name__ == '__main__':
    _watch(int(sys.argv[1]), float(sys.argv[2]))
