"""What every bag module shares: the one error type and the MCAP magic bytes."""

from __future__ import annotations

__all__ = ['BagError', 'MCAP_MAGIC', 'one_line']

MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(Exception):
    """A bag cannot be written, read or repaired; ``str(err)`` is a one-line reason."""



def one_line(exc: BaseException) -> str:
    """First line of an exception's text (``strerror`` of an ``OSError``)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__
