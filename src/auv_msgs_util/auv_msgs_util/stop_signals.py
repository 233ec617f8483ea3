"""Graceful stop of long-running commands on SIGINT and SIGTERM (one mechanism for all).

``timeout``, systemd, ``docker stop`` and CI runners send SIGTERM; a terminal sends SIGINT.
While a :class:`StopSignals` block is active either signal only sets a flag that the
command's loop polls; the command then stops, finalises its bag and metadata, writes its
outputs for the part that ran and exits with :meth:`StopSignals.exit_status`. A second
signal exits at once (status 128 + signal number); a bag left that way is completed by
``auv-servo bag repair``.

Exit statuses of the project's commands (documented in docs/failure_behaviour.md, "Exit statuses"):
:data:`EXIT_OK` 0, :data:`EXIT_INCOMPLETE` 1 (recording incomplete: disk full or I/O error),
:data:`EXIT_USAGE` 2 (bad input), 128 + signal number (130 SIGINT, 143 SIGTERM) for a job
with a defined end (``auv-servo run``, ``reestimate``) stopped early after clean finalisation.

Outside such a block a command is interrupted by an exception: SIGINT raises
``KeyboardInterrupt`` as usual and SIGTERM :class:`Terminated` (a ``KeyboardInterrupt``, so
one ``except`` serves both) once :func:`install_interrupt_handlers` ran (the console-script
entries, :mod:`auv_msgs_util.entry`); the command prints :func:`interrupted_line` and exits
with :func:`interrupt_status`.
"""

from __future__ import annotations

import _thread
import signal
import sys
import threading
from types import FrameType, TracebackType
from typing import Any, Callable

__all__ = ['EXIT_INCOMPLETE', 'EXIT_OK', 'EXIT_USAGE', 'STOP_SIGNALS', 'StopSignals',
           'Terminated', 'install_interrupt_handlers', 'interrupt_status', 'interrupted_line']

EXIT_OK = 0
EXIT_INCOMPLETE = 1
EXIT_USAGE = 2
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Terminated(KeyboardInterrupt):
    """SIGTERM as an exception in the main thread (what ``KeyboardInterrupt`` is to SIGINT)."""


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise Terminated()


def install_interrupt_handlers() -> None:
    """SIGINT raises ``KeyboardInterrupt``, SIGTERM :class:`Terminated`; a signal the process
    was started with ignored (``nohup``, a background job) stays ignored. Main thread only.

    An interrupt raised where Python cannot propagate it (a handler that runs inside a weakref
    callback or ``__del__``: Python prints "Exception ignored" and goes on, so a SIGTERM
    would be lost and the command end with status 0) is sent again as its signal, so it
    reaches the command."""
    for s, handler in ((signal.SIGINT, signal.default_int_handler),
                       (signal.SIGTERM, _raise_terminated)):
        if signal.getsignal(s) is not signal.SIG_IGN:
            signal.signal(s, handler)
    if not isinstance(sys.unraisablehook, _Redeliver):
        sys.unraisablehook = _Redeliver(sys.unraisablehook)


#: After an interrupt was swallowed, the delay before it is signalled again [s].
REDELIVER_DELAY_S = 0.01


class _Redeliver:
    # sys.unraisablehook: an interrupt that a callback swallowed is signalled again from a
    # timer thread, so its handler runs at one of the main thread's checks after this hook
    # (any signal sent from the hook itself has its handler run in the hook, and lost again);
    # swallowed again, it is sent again
    def __init__(self, previous: Callable[[Any], object]) -> None:
        self.previous = previous

    def __call__(self, unraisable: Any) -> None:
        exc = unraisable.exc_value
        if isinstance(exc, KeyboardInterrupt):
            again = threading.Timer(REDELIVER_DELAY_S, _thread.interrupt_main, args=(
                signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT,))
            again.daemon = True
            again.start()
            return
        self.previous(unraisable)


def interrupt_status(exc: BaseException | int) -> int:
    """Exit status of a command interrupted by ``exc`` (or by signal number ``exc``): 130 for
    SIGINT (``KeyboardInterrupt``), 143 for SIGTERM (:class:`Terminated`)."""
    if isinstance(exc, BaseException):
        exc = signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT
    return 128 + int(exc)


def interrupted_line(prog: str, exc: BaseException | int) -> str:
    """The one line an interrupted command ends with: ``PROG: interrupted`` (SIGINT) or
    ``PROG: interrupted by SIGTERM``."""
    signum = interrupt_status(exc) - 128
    return f'{prog}: interrupted' + ('' if signum == signal.SIGINT
                                     else f' by {signal.Signals(signum).name}')


class StopSignals:
    """Context manager turning SIGINT / SIGTERM into a polled stop request.

    Outside the main thread (where Python cannot install handlers) it installs nothing and
    :attr:`requested` stays ``False``.

    Examples
    --------
    >>> with StopSignals() as stop:
    ...     while not stop.requested:
    ...         break  # one unit of work per iteration
    """

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    def __call__(self) -> bool:
        """Same as :attr:`requested` (usable as a ``should_stop`` callback)."""
        return self.signum is not None

    @property
    def name(self) -> str | None:
        """``'SIGINT'`` / ``'SIGTERM'`` once requested, else ``None``."""
        return None if self.signum is None else signal.Signals(self.signum).name

    def exit_status(self) -> int:
        """128 + signal number once requested (130 SIGINT, 143 SIGTERM), else 0."""
        return EXIT_OK if self.signum is None else 128 + int(self.signum)

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.signum is not None:
            raise SystemExit(128 + signum)  # second signal: give up finalising
        self.signum = signum

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in STOP_SIGNALS}
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)
        self._old = {}
