"""The ``main()`` every node executable shares: init, spin, clean exit on Ctrl-C / SIGTERM."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


def make_executor() -> Any:
    """The executor a node process spins: rclpy's EventsExecutor (about 12x the callback
    throughput of SingleThreadedExecutor on this machine, so less latency per hop), or
    SingleThreadedExecutor when ``AUV_SERVO_EXECUTOR=single``."""
    if os.environ.get('AUV_SERVO_EXECUTOR', 'events') == 'single':
        return SingleThreadedExecutor()
    from rclpy.experimental import EventsExecutor
    return EventsExecutor()


def _wants_help(args: Sequence[str]) -> bool:
    own = list(args)
    if '--ros-args' in own:
        own = own[:own.index('--ros-args')]
    return any(a in ('-h', '--help') for a in own)


def run_node(factory: Callable[[], Node], prog: str, args: Sequence[str] | None = None, *,
             description: str = '', params: Sequence[Any] = ()) -> int:
    """Create the node with ``factory`` and spin it until SIGINT or SIGTERM.

    The signals only set a flag that the spin loop checks every 0.1 s, so a callback is never
    interrupted half-way and the node is destroyed before the context: exit status 0. The
    shutdown is logged, and a lifecycle node passes through its shutdown transition first. Invalid
    parameters given at start-up print one line ``prog: error: ...`` and exit 2. ``-h`` /
    ``--help`` (before ``--ros-args``) prints ``description`` and the parameter table.
    """
    argv = list(sys.argv[1:] if args is None else args)
    if _wants_help(argv):
        from auv_msgs_util.ros_params import format_parameter_help
        print(f'usage: {prog} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
              f'[-r FROM:=TO ...]]\n\n{description.strip()}\n\nparameters:\n'
              f'{format_parameter_help(params)}')
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    stopped_by: list[str] = []

    def on_signal(signum: int, frame: Any) -> None:
        stopped_by.append(signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = make_executor()
    code = 0
    try:
        node = factory()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (ValueError, ParameterException) as exc:
        print(f'{prog}: error: {str(exc).splitlines()[0]}', file=sys.stderr)
        code = 2
    finally:
        if node is not None and code == 0:
            from auv_msgs_util.node_lifecycle import shutdown
            shutdown(node, stopped_by[0] if stopped_by else 'context shut down')
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code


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
