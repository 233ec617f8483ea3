"""``auv-servo up``: start the node graph as separate processes, without ``ros2 launch``.

What runs comes from the bringup description (:mod:`auv_plant_sim.graph.bringup`, which extends
:mod:`auv_sonar_servo.bringup`), the one ``sim.launch.py`` and ``servo.launch.py`` start. Each
node is its console script in a process of its own (own session: a terminal's Ctrl-C reaches
only this supervisor, which forwards it once), on this shell's ROS domain and discovery
settings, as ``ros2 launch`` runs it. Every line a node writes is printed with its name in
front (``[auv1/plant_sim] ...``, stderr to stderr).

Stopping: SIGINT or SIGTERM (or ``--duration`` S seconds of the graph's clock) sends SIGINT to
the nodes, then to the recorder, so the bag holds the nodes' last messages and is finished;
each has ``--stop-timeout`` seconds before SIGTERM, then SIGKILL. A second signal gives up:
what still runs is killed (a bag left so is completed by ``auv-servo bag repair``).

Exit status: 0 once every node stopped cleanly (status 0, or the exit watchdog's status 1
after a middleware teardown hang, warned about); 130 / 143 when a signal stopped a
``--duration`` run early; 3 when a node died (its name and status in the error line, the
others stopped) or did not stop cleanly; 2 for a usage error. With ``--respawn`` a node that
exits is restarted after ``--respawn-delay`` seconds, except on status 2 (bad arguments or
parameters would fail again).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any, Callable

from auv_msgs_util.errors import UserError
from auv_msgs_util.node_main import params_file_problem
from auv_msgs_util.stop_signals import EXIT_USAGE, StopSignals
from auv_plant_sim.graph.args import GRAPH_FAILURE_EXIT
from auv_plant_sim.graph.bringup import recorder_node, sim_nodes, vehicle_namespaces
from auv_plant_sim.graph.up_args import add_arguments
from auv_sonar_servo.bringup import NodeSpec, servo_nodes

__all__ = ['add_arguments', 'describe_status', 'find_executable', 'graph_of', 'run', 'Child',
           'Supervisor']

PROG = 'auv-servo up'
#: What node_main.arm_exit_watchdog (faulthandler) writes when a node's teardown hangs.
WATCHDOG_LINE = re.compile(r'^Timeout \(\d+:\d\d:\d\d(\.\d+)?\)!$')
POLL_S = 0.05


def describe_status(code: int) -> str:
    """``status 2`` or ``signal SIGKILL`` (a negative Popen return code)."""
    if code < 0:
        with contextlib.suppress(ValueError):
            return f'signal {signal.Signals(-code).name}'
    return f'status {code}'


def find_executable(spec: NodeSpec, prefixes: str | None = None) -> Path:
    """The console script of ``spec``: beside the running ``auv-servo`` (a venv's bin/), in
    ``<prefix>/lib/<package>/`` of each ``AMENT_PREFIX_PATH`` prefix (a colcon install), beside
    this Python, else on ``PATH``; UserError naming it when none is found."""
    env = os.environ.get('AMENT_PREFIX_PATH', '') if prefixes is None else prefixes
    candidates = [Path(sys.argv[0]).resolve().parent / spec.executable]
    candidates += [Path(p) / 'lib' / spec.package / spec.executable
                   for p in env.split(os.pathsep) if p]
    candidates.append(Path(sys.executable).parent / spec.executable)
    on_path = shutil.which(spec.executable)
    candidates += [Path(on_path)] if on_path else []
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    raise UserError(f'{spec.executable}: no executable of package {spec.package} found (looked '
                    "beside auv-servo, in lib/<package> of AMENT_PREFIX_PATH and on PATH); is "
                    'the package installed?')


def graph_of(args: argparse.Namespace) -> tuple[list[NodeSpec], bool]:
    """The nodes ``args`` ask for, in start order, and whether the graph runs on sim time."""
    for path in args.params_file:
        problem = params_file_problem(path)
        if problem:
            raise UserError(problem)
    files = [str(Path(p).resolve()) for p in args.params_file]
    if args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        raise UserError(f'--duration = {args.duration} is not allowed: must be > 0 (s)')
    for name in ('respawn_delay', 'stop_timeout'):
        value = getattr(args, name)
        if not (value >= 0 and math.isfinite(value)):
            raise UserError(f"--{name.replace('_', '-')} = {value} is not allowed: must be >= 0 "
                            '(s)')
    record_dir = None if args.record is None else str(args.record)
    if args.record is not None and args.record.is_dir() and any(args.record.iterdir()) \
            and not args.overwrite:
        raise UserError(f'--record {args.record}: already exists and is not empty (--overwrite '
                        'replaces the bag in it)')
    try:
        if args.servo_only:
            if args.vehicles != 1:
                raise UserError(f'--vehicles = {args.vehicles} is not allowed with --servo-only: '
                                "one vehicle's servo (--namespace names it)")
            nodes = servo_nodes(args.namespace or '/', files, use_sim_time=args.use_sim_time)
            if record_dir is not None:
                nodes.insert(0, recorder_node(vehicle_namespaces(1, args.namespace or '/'),
                                              record_dir, overwrite=args.overwrite,
                                              use_sim_time=args.use_sim_time))
            return nodes, bool(args.use_sim_time)
        if args.use_sim_time:
            raise UserError('--use-sim-time is only for --servo-only (the simulated graph '
                            'always runs on the plant\'s /clock)')
        return sim_nodes(args.vehicles, files, namespace=args.namespace or '/',
                         sim_speed=args.sim_speed, record=record_dir is not None,
                         record_dir=record_dir, overwrite=args.overwrite), True
    except UserError as exc:   # the description's field names as the options spell them
        text = str(exc)
        for field in ('vehicles', 'namespace', 'sim_speed'):
            if text.startswith(f'{field} = '):
                text = f"--{field.replace('_', '-')}{text[len(field):]}"
        raise UserError(text) from None


class Child:
    """One node process: its description, command line, the process and how often it started."""

    def __init__(self, spec: NodeSpec, command: list[str]) -> None:
        self.spec = spec
        self.command = command
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0
        self.watchdog_fired = False
        self.restart_at: float | None = None     # monotonic time of a pending respawn
        self._pumps: list[threading.Thread] = []

    @property
    def label(self) -> str:
        """The node's name with its namespace (``auv1/plant_sim``)."""
        return self.spec.label


class Supervisor:
    """Start, watch and stop the node processes of one graph (see module docstring)."""

    def __init__(self, nodes: list[NodeSpec], *, respawn: bool = False,
                 respawn_delay_s: float = 1.0, stop_timeout_s: float = 10.0,
                 out: IO[str] | None = None, err: IO[str] | None = None) -> None:
        self.children = [Child(spec, spec.command(find_executable(spec))) for spec in nodes]
        self.respawn = respawn
        self.respawn_delay_s = respawn_delay_s
        self.stop_timeout_s = stop_timeout_s
        self.out = out or sys.stdout
        self.err = err or sys.stderr
        self._lock = threading.Lock()
        width = max(len(c.label) for c in self.children)
        self._prefix = {c.label: f'[{c.label}]'.ljust(width + 2) + ' ' for c in self.children}
        self.env = dict(os.environ, PYTHONUNBUFFERED='1')
        self.env.setdefault('RCUTILS_COLORIZED_OUTPUT', '1' if self.err.isatty() else '0')

    def say(self, text: str) -> None:
        """One line of the supervisor's own, to stderr."""
        self._write(self.err, f'{PROG}: {text}\n')

    def _write(self, stream: IO[str], text: str) -> None:
        with self._lock:
            stream.write(text)
            stream.flush()

    def _pump(self, child: Child, source: IO[bytes], target: IO[str]) -> None:
        prefix = self._prefix[child.label]
        for raw in iter(source.readline, b''):
            line = raw.decode(errors='replace').rstrip('\n')
            if WATCHDOG_LINE.match(line):
                child.watchdog_fired = True
            self._write(target, prefix + line + '\n')
        source.close()

    def start(self, child: Child) -> None:
        """Start ``child``'s process and the threads that print its output."""
        child.proc = subprocess.Popen(
            child.command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, env=self.env, start_new_session=True,
            preexec_fn=_die_with_parent)
        child.starts += 1
        child.watchdog_fired = False
        child.restart_at = None
        assert child.proc.stdout is not None and child.proc.stderr is not None
        child._pumps = [threading.Thread(target=self._pump, args=(child, s, t), daemon=True)
                        for s, t in ((child.proc.stdout, self.out),
                                     (child.proc.stderr, self.err))]
        for t in child._pumps:
            t.start()
        again = f' (start {child.starts})' if child.starts > 1 else ''
        self.say(f'started {child.label}{again}: pid {child.proc.pid}')

    def start_all(self) -> None:
        """Start every node in the description's order."""
        for child in self.children:
            self.start(child)

    def _drain(self, child: Child) -> None:
        for t in child._pumps:
            t.join(timeout=2.0)

    def check(self) -> Child | None:
        """Handle nodes that exited since the last call: respawn them (``respawn``) or return
        the first that died (the graph has to stop)."""
        now = time.monotonic()
        for child in self.children:
            if child.restart_at is not None:
                if now >= child.restart_at:
                    self.start(child)
                continue
            assert child.proc is not None
            code = child.proc.poll()
            if code is None:
                continue
            self._drain(child)
            if self.respawn and code != EXIT_USAGE:
                self.say(f'{child.label} exited with {describe_status(code)}; respawning in '
                         f'{self.respawn_delay_s:g} s')
                child.restart_at = now + self.respawn_delay_s
                continue
            return child
        return None

    def stop_all(self) -> list[Child]:
        """SIGINT to the nodes, then to the recorder (each group SIGTERM, then SIGKILL, after
        ``stop_timeout_s``); the children that did not stop cleanly."""
        recorders = [c for c in self.children if c.spec.executable == 'record']
        nodes = [c for c in self.children if c not in recorders]
        for group in (nodes, recorders):
            running = [c for c in group if c.proc is not None and c.restart_at is None]
            self._signal_until_exited(running)
        unclean = []
        for child in self.children:
            if child.proc is None or child.restart_at is not None:
                continue
            self._drain(child)
            code = child.proc.returncode
            if code == 1 and child.watchdog_fired:
                self.say(f'warning: {child.label} was ended by its exit watchdog (the '
                         'middleware hung in its teardown)')
            elif code != 0:
                unclean.append(child)
        return unclean

    def _signal_until_exited(self, children: list[Child]) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            running = [c for c in children if c.proc is not None and c.proc.poll() is None]
            if not running:
                return
            if sig != signal.SIGINT:
                self.say(f'{", ".join(c.label for c in running)} still running after '
                         f'{self.stop_timeout_s:g} s: {signal.Signals(sig).name}')
            for c in running:
                assert c.proc is not None
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    if sig == signal.SIGKILL:   # the whole session: a node's children go too
                        os.killpg(c.proc.pid, sig)
                    else:
                        c.proc.send_signal(sig)
            deadline = time.monotonic() + self.stop_timeout_s
            for c in running:
                assert c.proc is not None
                with contextlib.suppress(subprocess.TimeoutExpired):
                    c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))

    def kill_all(self) -> None:
        """SIGKILL whatever still runs (the second signal, or a bug), and reap it."""
        for child in self.children:
            if child.proc is not None and child.proc.poll() is None:
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(child.proc.pid, signal.SIGKILL)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.proc.wait(timeout=5.0)


def _libc_prctl() -> Any:
    with contextlib.suppress(Exception):
        import ctypes
        return ctypes.CDLL(None).prctl
    return None


_PRCTL = _libc_prctl() if sys.platform.startswith('linux') else None


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the supervisor dies (Linux
    ``PR_SET_PDEATHSIG``, resolved before any fork), so a killed supervisor leaves no node
    behind."""
    if _PRCTL is not None:
        _PRCTL(1, int(signal.SIGTERM))      # PR_SET_PDEATHSIG = 1


class _ClockDeadline:
    """Whether the graph's clock passed the run's end: ``/clock`` at or past ``end_s`` on sim
    time (``relative``: ``end_s`` past the first ``/clock`` seen), else ``end_s`` wall seconds
    after the start."""

    def __init__(self, end_s: float, sim_time: bool, relative: bool) -> None:
        self.end_s = end_s
        self.sim_time = sim_time
        self.relative = relative
        self.start = time.monotonic()
        self.first_ns: int | None = None
        self.latest_ns: int | None = None
        self._spin: Callable[[], None] = lambda: time.sleep(POLL_S)
        self._close: Callable[[], None] = lambda: None
        if sim_time:
            self._subscribe()

    def _subscribe(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        context = Context()
        rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
        node = rclpy.create_node('auv_servo_up', context=context)

        def on_clock(msg: Any) -> None:
            ns = int(msg.clock.sec) * 1_000_000_000 + int(msg.clock.nanosec)
            if self.first_ns is None:
                self.first_ns = ns
            self.latest_ns = ns

        node.create_subscription(Clock, '/clock', on_clock, QoSProfile(
            depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        self._spin = lambda: executor.spin_once(timeout_sec=POLL_S)

        def close() -> None:
            executor.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=context)
        self._close = close

    def wait(self) -> None:
        """Serve the clock subscription for about one poll period."""
        self._spin()

    def reached(self) -> bool:
        """Whether the end has come."""
        if not self.sim_time:
            return time.monotonic() - self.start >= self.end_s
        if self.latest_ns is None or self.first_ns is None:
            return False
        base = self.first_ns if self.relative else 0
        return (self.latest_ns - base) * 1e-9 >= self.end_s - 1e-9

    def clock_s(self) -> float:
        """The graph's clock now [s] (sim time, else wall seconds since the start)."""
        if not self.sim_time:
            return time.monotonic() - self.start
        return (self.latest_ns or 0) * 1e-9

    def close(self) -> None:
        """Drop the subscription (and its rclpy context)."""
        self._close()


def run(args: argparse.Namespace) -> int:
    """``auv-servo up``."""
    nodes, sim_time = graph_of(args)
    supervisor = Supervisor(nodes, respawn=args.respawn, respawn_delay_s=args.respawn_delay,
                            stop_timeout_s=args.stop_timeout)
    domain = os.environ.get('ROS_DOMAIN_ID', '0') or '0'
    clock = 'sim time (/clock)' if sim_time else 'system time'
    until = f', for {args.duration:g} s of {clock}' if args.duration else ' until Ctrl-C'
    supervisor.say(f'{len(nodes)} nodes on ROS domain {domain}, {clock}{until}')
    deadline = None
    died: Child | None = None
    stopped_by: str | None = None
    with StopSignals() as stop:
        try:
            if args.duration:
                # servo-only on sim time: /clock is someone else's, it need not start at 0
                deadline = _ClockDeadline(args.duration, sim_time, relative=args.servo_only)
            supervisor.start_all()
            while True:
                if stop.requested:
                    stopped_by = stop.name
                    break
                if deadline is not None and deadline.reached():
                    supervisor.say(f'{args.duration:g} s of {clock} reached: stopping')
                    break
                died = supervisor.check()
                if died is not None:
                    assert died.proc is not None
                    supervisor.say(f'error: {died.label} exited with '
                                   f'{describe_status(died.proc.returncode)}; stopping the graph')
                    break
                if deadline is not None:
                    deadline.wait()
                else:
                    time.sleep(POLL_S)
            if stopped_by:
                supervisor.say(f'{stopped_by}: stopping every node')
            unclean = [c for c in supervisor.stop_all() if c is not died]
        finally:
            supervisor.kill_all()
            if deadline is not None:
                deadline.close()
    if args.record is not None:
        supervisor.say(f'bag: {args.record}')
    if died is not None:
        assert died.proc is not None
        print(f'auv-servo: error: node {died.label} exited with '
              f'{describe_status(died.proc.returncode)}', file=sys.stderr)
        return GRAPH_FAILURE_EXIT
    if unclean:
        print('auv-servo: error: did not stop cleanly: ' + ', '.join(
            f'{c.label} ({describe_status(c.proc.returncode if c.proc else 0)})'
            for c in unclean), file=sys.stderr)
        return GRAPH_FAILURE_EXIT
    if stopped_by and args.duration:
        return stop.exit_status()
    return 0
