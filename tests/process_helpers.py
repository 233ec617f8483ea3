"""Test helpers (not shipped in any package): stop node subprocesses, play a bag fast.

Benchmarks import this module too (``benchmarks/`` puts ``tests/`` on ``sys.path``); tests start
their processes with the ``spawn`` fixture of ``tests/conftest.py``, which uses these.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
import warnings
from pathlib import Path
from typing import Iterable, Sequence

from rclpy.context import Context

from auv_msgs_util.player import BagPlayer
from auv_msgs_util.rosbag2_mcap import BagError


# What node_main.arm_exit_watchdog (faulthandler) writes when a node's exit is held up
WATCHDOG_LINE = re.compile(r'^Timeout \(\d+:\d\d:\d\d(\.\d+)?\)!$', re.M)


def exit_ok(code: int, stderr: str) -> bool:
    """A node process stopped well: status 0, or the exit watchdog's status 1 with its timeout
    line (the middleware livelocked in the node's teardown; docs/nodes.md, "Stopping a node"), which
    is warned about so a run shows it."""
    fired = WATCHDOG_LINE.search(stderr) if code == 1 else None
    if fired is not None:
        warnings.warn('a node process was ended by its exit watchdog (middleware teardown '
                      'hung): ' + stderr[fired.start():][:1500])
        return True
    return code == 0


class Spawned(subprocess.Popen):
    """A process started in a session of its own; stderr in ``stderr_path`` unless piped."""

    stderr_path: Path | None = None

    def stderr_text(self, tail: int | None = 4000) -> str:
        """What the process wrote to stderr so far (its last ``tail`` characters)."""
        if self.stderr_path is None:
            return ''
        text = self.stderr_path.read_text(errors='replace')
        return text if tail is None else text[-tail:]


def _exited(p: subprocess.Popen, timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` [s] for ``p`` to exit without reaping it (its pid, and so its
    session id, stays ours until :meth:`Popen.wait`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if p.returncode is not None:
            return True
        try:
            if os.waitid(os.P_PID, p.pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is not None:
                return True
        except ChildProcessError:
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)


def stop_processes(procs: Sequence[subprocess.Popen], sig: int = signal.SIGTERM,
                   timeout_s: float = 10.0) -> list[int]:
    """Stop every process still running: ``sig``, then SIGTERM, then SIGKILL.

    Each step waits up to ``timeout_s`` [s] for all of them. A :class:`Spawned` process (own
    session) gets the SIGKILL to its whole session, also when it exited and left children
    running. Every process is reaped. Returns the exit statuses (a negative status is the
    signal that ended a killed process).
    """
    for step in dict.fromkeys([sig, signal.SIGTERM]):
        running = [p for p in procs if not _exited(p, 0)]
        if not running:
            break
        for p in running:
            p.send_signal(step)
        deadline = time.monotonic() + timeout_s
        for p in running:
            _exited(p, max(0.0, deadline - time.monotonic()))
    for p in procs:
        if p.returncode is None and isinstance(p, Spawned):
            try:            # not reaped yet: the session id cannot have been reused
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        elif p.returncode is None and not _exited(p, 0):
            p.kill()
        p.wait(timeout=timeout_s)
    return [int(p.returncode) for p in procs]


def play_bag_fast(bag: str, *, context: Context | None = None,
                  topics: Iterable[str] | None = None, wait_for_subscribers: int = 0,
                  timeout_s: float = 10.0, node_name: str = 'bag_player') -> int:
    """Publish every message of ``bag`` as fast as possible (for tests); return the count.

    Parameters
    ----------
    wait_for_subscribers
        Before publishing, wait (up to ``timeout_s`` [s]) until every topic publisher is
        matched by at least this many subscriptions.

    Raises
    ------
    BagError
        Bad bag, or the subscribers did not appear in time.
    """
    player = BagPlayer(bag, rate=None, topics=topics, context=context, node_name=node_name)
    try:
        deadline = time.monotonic() + timeout_s
        while wait_for_subscribers and any(
                p.get_subscription_count() < wait_for_subscribers
                for p in player.topic_publishers().values()):
            if time.monotonic() > deadline:
                raise BagError(f'no {wait_for_subscribers} subscriber(s) on every played '
                               f'topic within {timeout_s} s')
            time.sleep(0.01)
        return player.play()
    finally:
        player.destroy_node()
