"""Test helpers (not shipped in any package): stop node subprocesses, play a bag fast.

Benchmarks import this module too (``benchmarks/`` puts ``tests/`` on ``sys.path``).
"""

from __future__ import annotations

import signal
import subprocess
import time
from typing import Iterable, Sequence

from rclpy.context import Context

from auv_msgs_util.player import BagPlayer
from auv_msgs_util.rosbag2_mcap import BagError


def stop_processes(procs: Sequence[subprocess.Popen], sig: int = signal.SIGTERM,
                   timeout_s: float = 10.0) -> list[int]:
    """Signal every node process still running, wait for each, kill any that hangs.

    Returns the exit statuses (a negative status is the signal that ended a killed process).
    """
    for p in procs:
        if p.poll() is None:
            p.send_signal(sig)
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=timeout_s)
    return [p.returncode for p in procs]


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
