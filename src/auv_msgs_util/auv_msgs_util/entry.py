"""Console-script entries: an interrupt ends a command with one line, from its first instant.

A console script imports its module before calling it, and the imports (rclpy, numpy, dask)
take seconds: a Ctrl-C then printed a ``KeyboardInterrupt`` traceback from inside an import,
or the ``ImportError`` / ``KeyError`` of a half-initialised module. :func:`run_entry` installs,
before any heavy import, handlers under which SIGINT / SIGTERM print ``PROG: interrupted``
(:func:`~auv_msgs_util.stop_signals.interrupted_line`) and end the process at once with
130 / 143: nothing has been written yet. Once the command is loaded, SIGINT raises
``KeyboardInterrupt`` and SIGTERM :class:`~auv_msgs_util.stop_signals.Terminated`
(:func:`~auv_msgs_util.stop_signals.install_interrupt_handlers`; commands with a defined end
install :class:`~auv_msgs_util.stop_signals.StopSignals`, nodes their own handlers), and an
interrupt that reaches the entry ends the same way. This module imports only the standard
library and :mod:`auv_msgs_util.stop_signals`.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import signal
import sys
from types import FrameType
from typing import Callable, Iterator, NoReturn

from auv_msgs_util.stop_signals import (STOP_SIGNALS, install_interrupt_handlers,
                                        interrupt_status, interrupted_line)

__all__ = ['exit_on_signal', 'foxglove_bridge', 'main_of', 'play', 'record', 'run_entry']


def _exit_at_once(prog: str) -> Callable[[int, FrameType | None], None]:
    def handler(signum: int, frame: FrameType | None) -> None:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        with contextlib.suppress(OSError):
            os.write(2, (interrupted_line(prog, signum) + '\n').encode())
        os._exit(interrupt_status(signum))
    return handler


@contextlib.contextmanager
def exit_on_signal(prog: str) -> Iterator[None]:
    """Within the block SIGINT / SIGTERM print ``PROG: interrupted`` and exit at once (for
    work that writes nothing: imports, argument parsing); after it,
    :func:`~auv_msgs_util.stop_signals.install_interrupt_handlers`. Main thread only; a signal
    the process was started with ignored stays ignored."""
    handler = _exit_at_once(prog)
    for s in STOP_SIGNALS:
        if signal.getsignal(s) is not signal.SIG_IGN:
            signal.signal(s, handler)
    try:
        yield
    finally:
        install_interrupt_handlers()


def run_entry(prog: str, load: Callable[[], Callable[[], int | None]]) -> NoReturn:
    """Exit with the status of ``load()()``: ``load`` imports (and may parse arguments) under
    :func:`exit_on_signal`, the command it returns runs with the interrupt exceptions; an
    interrupt reaching here prints one line and exits 130 (SIGINT) or 143 (SIGTERM); a closed
    stdout (a pipe whose reader ended) exits 141 without a traceback."""
    with exit_on_signal(prog):
        command = load()
    try:
        code = command()
    except KeyboardInterrupt as exc:       # Terminated (SIGTERM) included
        print(interrupted_line(prog, exc), file=sys.stderr)
        code = interrupt_status(exc)
    except BrokenPipeError:
        # the reader of stdout went away (`--help | head`): end as a shell command killed by
        # SIGPIPE does, quietly, with 128 + 13; stdout points at /dev/null so the
        # interpreter's final flush does not raise again
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        code = 128 + signal.SIGPIPE
    # the work is done: an interrupt while the interpreter shuts down ends it at once
    handler = _exit_at_once(prog)
    for s in STOP_SIGNALS:
        if signal.getsignal(s) is not signal.SIG_IGN:
            signal.signal(s, handler)
    sys.exit(code)


def main_of(module: str, attr: str = 'main') -> Callable[[], Callable[[], int | None]]:
    """A :func:`run_entry` loader: import ``module`` and return its ``attr``."""
    def load() -> Callable[[], int | None]:
        fn: Callable[[], int | None] = getattr(importlib.import_module(module), attr)
        return fn
    return load


def record() -> NoReturn:
    """Console script ``record``."""
    run_entry('record', main_of('auv_msgs_util.recorder'))


def play() -> NoReturn:
    """Console script ``play``."""
    run_entry('play', main_of('auv_msgs_util.player'))


def foxglove_bridge() -> NoReturn:
    """Console script ``foxglove_bridge``."""
    run_entry('foxglove_bridge', main_of('auv_msgs_util.foxglove_bridge'))
