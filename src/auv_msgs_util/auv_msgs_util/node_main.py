"""The ``main()`` every node executable shares: init, spin, clean exit on Ctrl-C / SIGTERM."""

from __future__ import annotations

import faulthandler
import os
import re
import signal
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from auv_msgs_util.errors import UserError
from auv_msgs_util.rclpy_compat import rcl_error_class

# A node's teardown (executor, node, context) and exit normally take well under a second; past
# this, the middleware is taken to be hung in it and the process ends anyway (status 1).
TEARDOWN_TIMEOUT_S = 5.0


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


def _ros_arguments(args: Sequence[str]) -> list[str]:
    """The tokens inside ``--ros-args ... [--]`` blocks."""
    out, inside = [], False
    for a in args:
        if a == '--ros-args':
            inside = True
        elif a == '--' and inside:
            inside = False
        elif inside:
            out.append(a)
    return out


def params_file_problem(path: str) -> str | None:
    """Why ``path`` cannot be a ROS 2 parameter file (one line), or None if it looks fine.

    Checks that it can be read, that it is YAML, and that its top level maps node names (or
    ``/**``) to mappings; anything rcl still refuses is reported by :func:`run_node` from
    rcl's own message.
    """
    import yaml
    try:
        with open(path, encoding='utf-8') as f:
            text = f.read()
    except (OSError, UnicodeDecodeError) as exc:
        return f'--params-file {path}: cannot be read ({getattr(exc, "strerror", None) or exc})'
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, 'problem_mark', None)
        where = f' at line {mark.line + 1}' if mark is not None else ''
        return f'--params-file {path}: not valid YAML{where}: {getattr(exc, "problem", exc)}'
    if data is not None and (not isinstance(data, dict)
                             or not all(isinstance(v, dict) for v in data.values())):
        return (f'--params-file {path}: not a ROS 2 parameter file: the top level must map '
                'node names (or /**) to {ros__parameters: {NAME: VALUE, ...}}')
    return None


def ros_arguments_problem(args: Sequence[str]) -> str | None:
    """The first ``--params-file`` of ``args`` that cannot be used, as one line, or None."""
    ros = _ros_arguments(args)
    for i, a in enumerate(ros):
        if a == '--params-file':
            if i + 1 >= len(ros):
                return '--params-file needs a file path'
            problem = params_file_problem(ros[i + 1])
            if problem:
                return problem
    return None


def rcl_error_line(exc: BaseException) -> str:
    """rcl's error message as one line, without its source locations."""
    text = ' '.join(str(exc).split())
    text = re.sub(r',? at \S+\.c:\d+', '', text)
    return text.removeprefix('failed to initialize rcl: ')


def _init_or_problem(args: Sequence[str] | None) -> str | None:
    """``rclpy.init``; if rcl refuses the arguments, its reason as one line (rcl's own
    "Failed to parse global arguments" log line is swallowed, any other init output kept)."""
    import tempfile
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
            problem = None
        except rcl_error_class() as exc:
            problem = rcl_error_line(exc)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        if problem is None:
            captured.seek(0)
            sys.stderr.write(captured.read().decode(errors='replace'))
            sys.stderr.flush()
    return problem


def arm_exit_watchdog() -> None:
    """From now on the process has :data:`TEARDOWN_TIMEOUT_S` [s] to exit; past that,
    ``faulthandler`` writes ``Timeout (0:00:05)!`` and every thread's Python stack to stderr
    and ends the process with status 1.

    faulthandler's watchdog is a C thread: it needs no GIL, which rclpy holds while the
    middleware is stuck in a node's teardown (Fast DDS 2.14 can livelock in
    ``DomainParticipant::set_listener`` when a discovery callback ends as the participant is
    deleted; docs/nodes.md, "Stopping a node"). ``faulthandler.cancel_dump_traceback_later()``
    disarms it.
    """
    faulthandler.dump_traceback_later(TEARDOWN_TIMEOUT_S, exit=True)


def run_node(factory: Callable[[], Node], prog: str, args: Sequence[str] | None = None, *,
             description: str = '', params: Sequence[Any] = (),
             bound_exit: bool = False) -> int:
    """Create the node with ``factory`` and spin it until SIGINT or SIGTERM.

    The signals only set a flag that the spin loop checks every 0.1 s, so a callback is never
    interrupted half-way and the node is destroyed before the context: exit status 0. The
    shutdown is logged, and a lifecycle node passes through its shutdown transition first.
    Invalid parameters given at start-up, a ``--params-file`` that is missing or malformed, ROS
    arguments rcl refuses, and (with ``strict_parameters:=true``) an override naming no
    declared parameter print one line ``prog: error: ...`` and exit 2. ``-h`` /
    ``--help`` (before ``--ros-args``) prints ``description`` and the parameter table as plain
    text (:func:`auv_msgs_util.help_text.plain_text`: no reST markup).
    With ``bound_exit`` (a node executable's ``main``; not for a caller in a process that
    goes on) the process has :data:`TEARDOWN_TIMEOUT_S` from the shutdown to exit, interpreter
    exit included (:func:`arm_exit_watchdog`).
    """
    argv = list(sys.argv[1:] if args is None else args)
    if _wants_help(argv):
        from auv_msgs_util.help_text import plain_text
        from auv_msgs_util.ros_params import COMMON_PARAMS, format_parameter_help
        print(f'usage: {prog} [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] '
              f'[-r FROM:=TO ...]]\n\n{plain_text(description.strip())}\n\nparameters:\n'
              f'{plain_text(format_parameter_help(tuple(params) + COMMON_PARAMS))}')
        return 0
    problem = ros_arguments_problem(argv)
    if problem is None:
        problem = _init_or_problem(args)
    if problem is not None:
        print(f'{prog}: error: {problem}', file=sys.stderr)
        return 2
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
    except (UserError, ParameterException) as exc:
        print(f'{prog}: error: {str(exc).splitlines()[0]}', file=sys.stderr)
        code = 2
    finally:
        if node is not None and code == 0:
            from auv_msgs_util.node_lifecycle import shutdown
            shutdown(node, stopped_by[0] if stopped_by else 'context shut down')
        if bound_exit:
            arm_exit_watchdog()
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code

