"""A pool's processes end with the command that started them, even when it is killed.

``ProcessPoolExecutor``'s processes wait for tasks on a pipe that they hold both ends of, and
the fork server lives while any of them does: a sweep, tune or ``reproduce`` killed with
SIGKILL (or crashing) would leave its fork server and pool processes running for good. On
Linux each of them asks the kernel for SIGKILL when its parent exits (``PR_SET_PDEATHSIG``):
the fork server when the command's process ends, a pool process when the fork server does.
Standard library only (the fork server imports it before anything else).
"""

from __future__ import annotations

import os
import signal
import sys

__all__ = ['PARENT_ENV', 'exit_with_parent']

#: Environment variable through which a command tells the fork server it starts its own pid
#: (:func:`exit_with_parent` in the server then checks its parent is that process).
PARENT_ENV = 'AUV_SERVO_POOL_PARENT'
#: ``prctl`` option: the signal this process gets when its parent exits.
PR_SET_PDEATHSIG = 1


def exit_with_parent(parent_pid: int | None = None) -> bool:
    """Have this process killed (SIGKILL) when its parent exits; True where that is set up
    (Linux), False elsewhere (nothing changes).

    The kernel sends the signal when the *thread* that created this process exits, so call it
    only in a process whose parent's creating thread lives as long as the parent (the main
    thread, or the single-threaded fork server). With ``parent_pid`` the parent is checked to
    be that process after the request: one that has already gone ends this process at once.
    """
    if not sys.platform.startswith('linux'):
        return False
    import ctypes
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    if parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)
    return True
