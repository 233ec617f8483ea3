"""A disk that fills up, for the tests of what a full disk does to a bag (one copy)."""

from __future__ import annotations

import errno
import os
from typing import Any


class FullDisk:
    """File wrapper that raises ENOSPC once more than ``limit`` bytes were written."""

    def __init__(self, fh: Any, limit: int) -> None:
        self._fh, self._limit = fh, limit

    def write(self, data: bytes) -> int:
        if self._fh.tell() + len(data) > self._limit:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._fh.write(data)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fh, name)


def full_disk_writer(limit: int) -> type:
    """A :class:`~auv_msgs_util.bag_writer.Rosbag2Writer` whose disk is full after ``limit``
    bytes of its data file."""
    from auv_msgs_util.bag_writer import Rosbag2Writer

    class Writer(Rosbag2Writer):
        def _open_stream(self, path: Any) -> Any:
            return FullDisk(super()._open_stream(path), limit)

    return Writer


def fill_disk_at(monkeypatch: Any, limit: int) -> None:
    """Make every bag written in this test hit ENOSPC after ``limit`` bytes of its data file."""
    from auv_msgs_util.bag_writer import Rosbag2Writer

    real_open = Rosbag2Writer._open_stream
    monkeypatch.setattr(Rosbag2Writer, '_open_stream',
                        lambda self, p: FullDisk(real_open(self, p), limit))
