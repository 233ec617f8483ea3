"""Test-process environment, the three test tiers and the shared process fixture.

Environment: every ROS test creates its own rclpy Context; this file makes sure no two test
processes (or a test process and a developer's graph) ever see each other: an explicit
``ROS_DOMAIN_ID`` is kept, otherwise ``auv_msgs_util.ros_domain`` leases one that no other
process on the machine uses, held for the whole session (the processes a test starts inherit it).
Under pytest-xdist (``make test`` runs ``-n auto``) every worker leases a domain of its own, and
every ``graph`` and ``process`` test one more for itself (:func:`_test_domain`).

Tiers: every test carries exactly one of the markers registered in ``pytest.ini``:

``pure``
    no rclpy Context is initialised and no other process is started (cores, pipelines, bags,
    in-process sweeps);
``graph``
    rclpy nodes in the test process, no other process;
``process``
    starts other processes (``auv-servo`` and node executables, colcon, a Dask LocalCluster).

Collection fails for a test without exactly one tier marker. A guard makes a ``pure`` test that
initialises an rclpy Context or starts a process, and a ``graph`` test that starts a process,
fail (:class:`TierViolation`, also when the code under test swallows it). ``--tier-audit``
records instead of failing and lists every test whose marker is not the tier it needed.

Processes: the :func:`spawn` fixture starts a process in a session of its own, shows the tail
of its stderr in the report of a failing test, and stops whatever still runs at teardown
(SIGINT, then SIGTERM, then SIGKILL to its whole session, each wait bounded).
"""

from __future__ import annotations

import functools
import multiprocessing.util
import os
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import pytest

from auv_msgs_util.ros_domain import acquire_domain, isolate_process
from process_helpers import Spawned, stop_processes

if os.environ.get('PYTEST_XDIST_WORKER'):
    # an xdist worker inherits the controller's environment, its domain included: each worker
    # leases a domain of its own, so workers' graphs never see each other
    os.environ.pop('ROS_DOMAIN_ID', None)
DOMAIN_LEASE = isolate_process()
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    # started in the background of a shell script (or by nohup): SIGINT is ignored, and
    # every process a test starts would inherit that, so a Ctrl-C test could not send one;
    # a handler here is reset to the default in each child at exec
    signal.signal(signal.SIGINT, signal.default_int_handler)
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')

TIERS = ('pure', 'graph', 'process')
#: What each tier may use: 'graph' = initialise an rclpy Context, 'process' = start a process.
ALLOWED = {'pure': frozenset(), 'graph': frozenset({'graph'}),
           'process': frozenset({'graph', 'process'})}


@pytest.fixture(autouse=True)
def _test_domain(request: pytest.FixtureRequest,
                 monkeypatch: pytest.MonkeyPatch) -> Iterator[int | None]:
    """A ``graph`` or ``process`` test runs on a ROS domain of its own (``ROS_DOMAIN_ID`` set
    for the test, so the Contexts it creates and the processes it starts share it): what an
    earlier test of this process left on the graph (a node still being destroyed, a process
    still exiting) is never seen as a foreign publisher. Leased like the session's domain, so
    it holds no other process's participants either."""
    if tier_of(request.node) == 'pure':
        yield None
        return
    with acquire_domain() as lease:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(lease.domain_id))
        yield lease.domain_id


@pytest.fixture
def context():
    """An rclpy Context of its own for one test, shut down after it."""
    import rclpy
    from rclpy.context import Context
    ctx = Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


# -- tiers --------------------------------------------------------------------------------------
class TierViolation(RuntimeError):
    """A test used what its tier does not allow (an rclpy Context, another process)."""


class _Guard:
    """Which test runs now, what it may use, and what each test used."""

    def __init__(self) -> None:
        self.nodeid: str | None = None
        self.tier: str | None = None
        self.audit = False
        self.used: dict[str, set[str]] = defaultdict(set)
        self.fixtures: list[str] = []       # the fixtures being set up now (innermost last)
        self.fixture_used: dict[str, set[str]] = defaultdict(set)   # fixture name: kinds
        self.violations: dict[str, list[str]] = defaultdict(list)

    def check(self, kind: str, what: str) -> None:
        """Record that the running test uses ``kind``; raise if its tier forbids it."""
        nodeid, tier = self.nodeid, self.tier
        if nodeid is None or tier is None:
            return
        self.used[nodeid].add(kind)
        for name in self.fixtures:
            self.fixture_used[name].add(kind)
        if kind in ALLOWED.get(tier, ALLOWED['process']) or self.audit:
            return
        need = 'process' if kind == 'process' else 'graph'
        msg = f'a `{tier}` test {what}: mark it `{need}` (tests/conftest.py, pytest.ini)'
        self.violations[nodeid].append(msg)
        raise TierViolation(msg)


GUARD = _Guard()


def _argv(args: Any) -> str:
    words = [os.fspath(a) for a in args] if isinstance(args, (list, tuple)) else [str(args)]
    return ' '.join(str(w) for w in words)[:120]


def _wrap(owner: Any, name: str, kind: str, describe: Callable[..., str]) -> None:
    original = getattr(owner, name, None)
    if original is None or getattr(original, '_tier_guarded', False):
        return

    @functools.wraps(original)
    def guarded(*args: Any, **kwargs: Any) -> Any:
        GUARD.check(kind, describe(*args, **kwargs))
        return original(*args, **kwargs)

    guarded._tier_guarded = True  # type: ignore[attr-defined]
    setattr(owner, name, guarded)


def _install_guards() -> None:
    from rclpy.context import Context
    _wrap(Context, 'init', 'graph', lambda *a, **k: 'initialised an rclpy Context')
    # every subprocess.Popen (subprocess.run, asyncio, ...) goes through _execute_child
    _wrap(subprocess.Popen, '_execute_child', 'process',
          lambda self, args, *a, **k: f'started a process ({_argv(args)})')
    # multiprocessing's spawn/forkserver (Dask LocalCluster workers) and fork start methods
    _wrap(multiprocessing.util, 'spawnv_passfds', 'process',
          lambda path, args, *a, **k: f'started a process ({_argv(args)})')
    for name in ('fork', 'forkpty', 'posix_spawn', 'posix_spawnp', 'system'):
        _wrap(os, name, 'process', lambda *a, _n=name, **k: f'started a process (os.{_n})')


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption('--tier-audit', action='store_true',
                     help='record instead of failing what each test uses (rclpy Context, '
                          'processes) and list the tests whose tier marker does not match')


def _build_machine_caches() -> None:
    """Build, before any guard, what a library builds once per machine by starting a process:
    matplotlib's font cache runs ``fc-list`` on a machine that has none (a fresh CI machine),
    which would otherwise be charged to whichever test plots first."""
    import matplotlib.font_manager  # noqa: F401  (builds ~/.cache/matplotlib/fontlist*.json)


def pytest_configure(config: pytest.Config) -> None:
    GUARD.audit = bool(config.getoption('--tier-audit'))
    _build_machine_caches()
    _install_guards()


def tier_of(item: pytest.Item) -> str | None:
    """The item's tier marker (None where it has none or several)."""
    names = [m.name for m in item.iter_markers() if m.name in TIERS]
    return names[0] if len(names) == 1 else None


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Fail collection (before -m deselects anything) of a test without exactly one tier."""
    bad = []
    for item in items:
        names = [m.name for m in item.iter_markers() if m.name in TIERS]
        if len(names) != 1:
            bad.append(f'  {item.nodeid}: {names or "no tier marker"}')
    if bad and not GUARD.audit:
        raise pytest.UsageError(
            f'{len(bad)} test(s) without exactly one tier marker (pure, graph, process; '
            'see tests/conftest.py):\n' + '\n'.join(bad[:50]))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    # the guard covers fixture set-up and teardown too (a module fixture runs in its first
    # test's set-up and its last test's teardown)
    GUARD.nodeid, GUARD.tier = item.nodeid, tier_of(item) or 'process'
    try:
        return (yield)
    finally:
        GUARD.nodeid = GUARD.tier = None


@pytest.hookimpl(wrapper=True)
def pytest_fixture_setup(fixturedef: Any, request: pytest.FixtureRequest) -> Iterator[Any]:
    # what a (module-scoped, cached) fixture uses counts for every test that requests it
    GUARD.fixtures.append(f'{fixturedef.baseid}::{fixturedef.argname}')
    try:
        return (yield)
    finally:
        GUARD.fixtures.pop()


def _needed(item: pytest.Item) -> str:
    """The tier ``item`` needed: its own use, and that of every fixture it requests."""
    used = set(GUARD.used.get(item.nodeid, ()))
    names = set(getattr(item, 'fixturenames', ()))
    for key, kinds in GUARD.fixture_used.items():
        base, _, name = key.rpartition('::')
        if name in names and item.nodeid.startswith(base):
            used |= kinds
    return 'process' if 'process' in used else 'graph' if 'graph' in used else 'pure'


_TIMES: dict[str, list[float]] = {t: [0, 0.0] for t in TIERS}     # tier: [tests, seconds]
_RAN: set[str] = set()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> Iterator[Any]:
    report = yield
    violations = GUARD.violations.get(item.nodeid)
    if violations and report.passed and report.when != 'setup':
        report.outcome = 'failed'           # the code under test swallowed the TierViolation
        report.longrepr = '\n'.join(GUARD.violations.pop(item.nodeid))
    elif violations and report.failed:
        report.sections.append(('tier violations', '\n'.join(GUARD.violations.pop(item.nodeid))))
    spawner = item.stash.get(SPAWNER_KEY, None)
    if spawner is not None and report.failed:
        text = spawner.stderr_tails()
        if text:
            report.sections.append(('stderr of the processes spawn started', text))
    _RAN.add(item.nodeid)
    return report


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    # the per-tier totals are counted where reports arrive: in the one process of a serial
    # run, in the controller of an xdist run (a worker's report carries the test's keywords)
    names = [t for t in TIERS if t in report.keywords]
    if len(names) == 1:
        _TIMES[names[0]][1] += report.duration
        if report.when == 'call' or (report.when == 'setup' and not report.passed):
            _TIMES[names[0]][0] += 1


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int,
                            config: pytest.Config) -> None:
    ran = [f'{t} {int(n)} tests {s:.1f} s' for t, (n, s) in _TIMES.items() if n]
    if ran:
        terminalreporter.write_line('tiers: ' + ' | '.join(ran) + ' (set-up + call + teardown)')
    if not GUARD.audit:
        return
    lines = []
    for item in getattr(terminalreporter.config, '_tier_items', []):
        if item.nodeid not in _RAN:
            continue
        needed = _needed(item)
        marked = tier_of(item)
        if marked != needed:
            lines.append(f'  {item.nodeid}: marked {marked}, used {needed}')
    terminalreporter.write_line(f'tier audit: {len(lines)} test(s) whose marker differs from '
                                'what they used' + (':' if lines else ''))
    for line in lines:
        terminalreporter.write_line(line)


@pytest.hookimpl(trylast=True)
def pytest_collection_finish(session: pytest.Session) -> None:
    session.config._tier_items = list(session.items)  # type: ignore[attr-defined]


# -- processes ----------------------------------------------------------------------------------
class Spawner:
    """The ``spawn`` fixture: ``spawn(cmd, ...)`` starts a process, ``spawn.stop(...)``."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: list[Spawned] = []

    def __call__(self, cmd: Sequence[str | os.PathLike[str]], *,
                 stdout: Any = subprocess.DEVNULL, stderr: Any = None,
                 env: dict[str, str] | None = None, **kwargs: Any) -> Spawned:
        """Start ``cmd`` in a session of its own (``Popen`` keywords pass through).

        stderr goes to a log file read by :meth:`Spawned.stderr_text` unless ``stderr`` is
        given (``subprocess.PIPE``: the test reads it); ``env`` defaults to this process's.
        """
        log = None
        if stderr is None:
            path = self.log_dir / f'{len(self.procs):02d}_{Path(os.fspath(cmd[0])).name}.err'
            log = stderr = open(path, 'wb')
        try:
            p = Spawned([os.fspath(c) for c in cmd], stdout=stdout, stderr=stderr,
                        env=dict(os.environ) if env is None else env,
                        start_new_session=True, **kwargs)
        finally:
            if log is not None:
                log.close()
        p.stderr_path = Path(log.name) if log is not None else None
        self.procs.append(p)
        return p

    def stop(self, *procs: subprocess.Popen, sig: int = signal.SIGINT,
             timeout_s: float = 10.0) -> list[int]:
        """:func:`process_helpers.stop_processes` ``procs`` (default: all this test spawned)."""
        return stop_processes(list(procs) or self.procs, sig, timeout_s)

    def stderr_tails(self) -> str:
        """The last lines of each logged stderr, for a failing test's report."""
        parts = []
        for p in self.procs:
            status = f'exit {p.returncode}' if p.returncode is not None else 'running'
            text = p.stderr_text(3000) if p.stderr_path else '(stderr piped to the test)'
            parts.append(f'--- {_argv(p.args)} [{status}]\n{text}')
        return '\n'.join(parts)


SPAWNER_KEY = pytest.StashKey[Spawner]()


@pytest.fixture
def spawn(request: pytest.FixtureRequest,
          tmp_path_factory: pytest.TempPathFactory) -> Iterator[Spawner]:
    """Start processes for one test; at teardown stop those still running (bounded waits)."""
    spawner = Spawner(tmp_path_factory.mktemp('spawned'))
    request.node.stash[SPAWNER_KEY] = spawner
    try:
        yield spawner
    finally:
        stop_processes(spawner.procs, signal.SIGINT, timeout_s=5.0)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config: pytest.Config) -> None:
    """Bound the exit: a process still alive 120 s after the session shows its stacks and is
    killed (tests/exit_watchdog.py)."""
    import exit_watchdog
    exit_watchdog.start()
