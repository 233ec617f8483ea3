"""Private ROS domains: a ``ROS_DOMAIN_ID`` that no other process on this machine is using.

Two processes on the same DDS domain exchange every message of the topics they share, so two
graphs started side by side (two terminals, a CI matrix, ``&`` in a shell loop) receive each
other's ``/clock`` and ``/sonar/range``. :func:`acquire_domain` hands a process a domain of its
own, by two checks that together cover every other process:

* an ``flock`` held on ``<tmp>/ros_domain_locks/domain_<N>.lock`` for the lease's lifetime
  excludes the other users of this module (the kernel drops the lock when the process dies,
  so a crash never leaks a domain);
* the domain's UDP ports (RTPS: ``7400 + 250 N`` to ``7400 + 250 N + 249``, used by Fast DDS and
  Cyclone DDS) must be unbound in ``/proc/net/udp{,6}``, which excludes any DDS participant
  already running on it, whatever started it.

Also :func:`foreign_publishers`, the rule that tells a graph's own publishers from foreign ones
on a shared (visible) domain. No rclpy import: usable before ``rclpy.init``.
"""

from __future__ import annotations

import errno
import os
import socket
import tempfile
from pathlib import Path
from typing import Iterable, Mapping, Sequence
from auv_msgs_util.errors import UserError

#: Highest domain id RTPS ports allow (7400 + 250 * 232 + 249 < 65536).
MAX_DOMAIN_ID = 232
#: Domains whose ports lie outside Linux's ephemeral range (32768-60999): 1-101 and 215-232,
#: tried from 99 downwards (away from the small ids people pick by hand; 0 is the default).
POOL: tuple[int, ...] = tuple(range(99, 0, -1)) + (100, 101) + tuple(range(215, MAX_DOMAIN_ID + 1))
PORT_BASE = 7400
DOMAIN_GAIN = 250


class DomainUnavailableError(RuntimeError):
    """Every candidate domain is locked or in use by another process."""


def domain_ports(domain_id: int) -> range:
    """The UDP ports RTPS reserves for ``domain_id`` (discovery and user traffic)."""
    start = PORT_BASE + DOMAIN_GAIN * domain_id
    return range(start, start + DOMAIN_GAIN)


def bound_udp_ports(proc_net: Path = Path('/proc/net')) -> set[int] | None:
    """Local ports of every UDP socket on the machine, or None where /proc/net is missing."""
    ports: set[int] = set()
    found = False
    for name in ('udp', 'udp6'):
        try:
            lines = (proc_net / name).read_text().splitlines()[1:]
        except OSError:
            continue
        found = True
        for line in lines:
            fields = line.split()
            if len(fields) > 1 and ':' in fields[1]:
                ports.add(int(fields[1].rsplit(':', 1)[1], 16))
    return ports if found else None


def _port_free(port: int) -> bool:
    # Fallback without /proc: a bind without SO_REUSEADDR fails on any port a DDS
    # participant holds (they bind with SO_REUSEADDR, which does not admit us).
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        try:
            sock.bind(('', port))
        except OSError:
            return False
    return True


def domain_in_use(domain_id: int, bound: set[int] | None = None) -> bool:
    """True if a UDP socket is bound on one of ``domain_id``'s RTPS ports.

    ``bound`` is a snapshot from :func:`bound_udp_ports` (taken now if omitted).
    """
    ports = domain_ports(domain_id)
    if bound is None:
        bound = bound_udp_ports()
    if bound is not None:
        return any(p in ports for p in bound)
    # multicast discovery port and the first participants' unicast ports
    probe = [ports.start] + [ports.start + 10 + 2 * i + k for i in range(8) for k in (0, 1)]
    return not all(_port_free(p) for p in probe)


def parse_domain_id(value: str | int, what: str = 'ROS_DOMAIN_ID') -> int:
    """``value`` as a domain id; ValueError naming ``what`` and the allowed range otherwise."""
    try:
        domain = int(str(value).strip())
    except ValueError:
        domain = -1
    if not 0 <= domain <= MAX_DOMAIN_ID:
        raise UserError(f'{what} = {value!r} is not allowed: must be an integer '
                         f'0..{MAX_DOMAIN_ID}')
    return domain


def user_domain(environ: Mapping[str, str] = os.environ) -> int:
    """The domain ROS tools of this shell use: ``ROS_DOMAIN_ID``, 0 when unset or empty."""
    value = environ.get('ROS_DOMAIN_ID', '').strip()
    return parse_domain_id(value) if value else 0


def default_lock_dir() -> Path:
    """``<tmp>/ros_domain_locks``, shared by every user of the machine."""
    return Path(tempfile.gettempdir()) / 'ros_domain_locks'


class DomainLease:
    """A domain held by this process until :meth:`release` (or exit). A context manager."""

    def __init__(self, domain_id: int, fd: int | None) -> None:
        self.domain_id = domain_id
        self._fd = fd

    @property
    def held(self) -> bool:
        """True while the domain's lock is held."""
        return self._fd is not None

    def release(self) -> None:
        """Give the domain back (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None

    def __del__(self) -> None:
        self.release()

    def __enter__(self) -> 'DomainLease':
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def __repr__(self) -> str:
        return f'DomainLease(domain_id={self.domain_id}, held={self.held})'


def _try_lock(domain_id: int, lock_dir: Path) -> int | None:
    import fcntl
    if not lock_dir.is_dir():
        lock_dir.mkdir(parents=True, exist_ok=True)
        try:
            os.chmod(lock_dir, 0o1777)  # every user may lock, nobody may delete others' files
        except OSError:
            pass
    path = lock_dir / f'domain_{domain_id}.lock'
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError:
        return None  # e.g. another user's file we cannot open: treat the domain as taken
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            return None
        raise
    return fd


def lock_domain(domain_id: int, lock_dir: Path | None = None) -> DomainLease:
    """Hold ``domain_id``'s lock if free (a domain chosen by the user, so other users of this
    module avoid it); the lease is returned unheld when another process holds it."""
    return DomainLease(domain_id, _try_lock(domain_id, lock_dir or default_lock_dir()))


def acquire_domain(*, exclude: Iterable[int] = (), candidates: Sequence[int] = POOL,
                   lock_dir: Path | None = None) -> DomainLease:
    """Lease the first candidate domain that no other process uses.

    A candidate is taken when its lock file is free and, with the lock held, none of its UDP
    ports is bound. The user's domain (:func:`user_domain`) and ``exclude`` are skipped.

    Raises
    ------
    DomainUnavailableError
        When every candidate is locked or in use.
    """
    lock_dir = lock_dir or default_lock_dir()
    skip = set(exclude)
    try:
        skip.add(user_domain())
    except ValueError:
        pass
    for domain in candidates:
        if domain in skip:
            continue
        fd = _try_lock(domain, lock_dir)
        if fd is None:
            continue
        if domain_in_use(domain):
            os.close(fd)
            continue
        return DomainLease(domain, fd)
    raise DomainUnavailableError(
        f'no free ROS domain: all {len(candidates)} candidates are locked in {lock_dir} or '
        'have DDS ports bound; stop other ROS processes, or choose one with --domain N')


def isolate_process(environ: os._Environ | dict[str, str] = os.environ) -> DomainLease:
    """Put this process (and the processes it starts) on a domain of its own, localhost only.

    An explicit ``ROS_DOMAIN_ID`` in ``environ`` is kept (and locked if free, so other users of
    this module avoid it); otherwise one is leased and set. ``ROS_AUTOMATIC_DISCOVERY_RANGE``
    becomes ``LOCALHOST``. Keep the returned lease referenced for the process's lifetime.
    """
    environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if environ.get('ROS_DOMAIN_ID', '').strip():
        return lock_domain(user_domain(environ))
    lease = acquire_domain()
    environ['ROS_DOMAIN_ID'] = str(lease.domain_id)
    return lease


def foreign_publishers(observed: Mapping[str, Sequence[str]],
                       own: Mapping[str, int]) -> dict[str, list[str]]:
    """Topics with more publishers than the graph's own, with every publisher's node name.

    ``observed`` maps a topic to the node names (``/ns/name``) of all publishers the middleware
    reports; ``own`` maps a topic to the number of publishers the graph itself created. A
    foreign node may carry the same name as one of the graph's (the standalone executables do),
    so the rule compares counts, not names.
    """
    return {topic: list(names) for topic, names in observed.items()
            if len(names) > own.get(topic, 0)}


def describe_foreign(foreign: Mapping[str, Sequence[str]], own: Mapping[str, int],
                     domain_id: int) -> str:
    """One line naming the topics with foreign publishers, an example, and what to do.

    Publishers whose node the middleware has not named yet are counted as "unnamed".
    """
    topics = sorted(foreign)
    first = topics[0]
    names = [n for t in topics for n in foreign[t]]
    nodes = sorted({n for n in names if '_NODE_NAME_UNKNOWN_' not in n})
    unnamed = sum('_NODE_NAME_UNKNOWN_' in n for n in names)
    if unnamed:
        nodes.append(f'{unnamed} unnamed')
    return (f'foreign publisher on ROS domain {domain_id}: {", ".join(topics)} '
            f'({first}: {len(foreign[first])} publishers, the graph\'s own {own.get(first, 0)}; '
            f'publishing nodes {", ".join(nodes)}): another graph or node publishes there; '
            'stop it, or run without --visible/--domain (a private domain)')
