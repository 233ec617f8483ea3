"""rosbag2-compatible MCAP bags without rosbag2 (pure Python, no rclpy at import).

Writes exactly what ``ros2 bag record -s mcap`` writes on Jazzy: a bag folder with
``metadata.yaml`` (BagMetadata version 9) and ``<name>_0.mcap`` (profile ``ros2``,
``ros2msg`` schemas with dependent definitions, ``cdr`` messages, channel metadata
``offered_qos_profiles`` and ``topic_type_hash``, a ``rosbag2`` Metadata record, a Statistics
record, zstd chunks). Also reads such bags strictly (any corruption raises :class:`BagError`)
and repairs bags whose writer was killed before it could write the summary.

All times are integer nanoseconds; durations given as floats are seconds.
"""

from __future__ import annotations

import errno
import heapq
import io
import mmap
import os
import sys
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, NamedTuple, Sequence

import yaml
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    Footer,
    Header,
    Metadata,
    Schema,
    Statistics,
)
from mcap.writer import CompressionType, Writer

from auv_msgs_util.mcap_finish import finish_prefix

__all__ = [
    'BagError',
    'BagInfo',
    'FLUSH_BYTES',
    'FLUSH_LOG_PERIOD_S',
    'BagMessage',
    'RepairReport',
    'Rosbag2Writer',
    'TopicInfo',
    'iter_messages',
    'message_definition',
    'prepare_bag_dir',
    'qos_profile_to_yaml',
    'qos_profiles_from_yaml',
    'qos_profiles_to_dicts',
    'read_bag_info',
    'repair_bag',
]

MCAP_MAGIC = b'\x89MCAP0\r\n'
METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
SEPARATOR = '=' * 80
_INFINITE_NS = 2**63 - 1


#: Default flush bounds of :class:`Rosbag2Writer`: data reaches the disk before the unflushed
#: messages span 1 s of log (e.g. simulated) time or 1 MiB of message data (or 1 s of wall
#: time, ``flush_period_s``), whichever comes first.
FLUSH_LOG_PERIOD_S = 1.0
FLUSH_BYTES = 1024 * 1024
#: Free space [B] a writer holds in ``<bag>/.space_reserve`` while recording; a full disk
#: releases it to complete the kept prefix in place (summary, metadata.yaml).
RESERVE_BYTES = 64 * 1024
RESERVE_NAME = '.space_reserve'
_BAG_FILE_NAMES = ('metadata.yaml', 'metadata.yaml.tmp', RESERVE_NAME)


class BagError(Exception):
    """A bag cannot be written, read or repaired; ``str(err)`` is a one-line reason."""


def prepare_bag_dir(bag_dir: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Check that a new bag may be written to ``bag_dir`` (the one check of every command).

    The folder must not exist or be empty. With ``overwrite`` an existing *bag* folder
    (only ``metadata.yaml`` and ``*.mcap`` files) is emptied; anything else is never deleted.

    Parameters
    ----------
    bag_dir
        Bag folder to be created.
    overwrite
        Replace an existing recording (``--overwrite`` of the commands).

    Returns
    -------
    Path
        ``bag_dir`` (not created here).

    Raises
    ------
    BagError
        The folder holds a recording and ``overwrite`` is false, holds other files, or is
        not a directory (one-line reason naming it).
    """
    p = Path(bag_dir)
    if p.exists() and not p.is_dir():
        raise BagError(f'bag path {p} exists and is not a directory')
    if not p.is_dir():
        return p
    entries = list(p.iterdir())
    if not entries:
        return p
    if not overwrite:
        raise BagError(f'bag directory {p} already exists and is not empty (refusing to '
                       'replace a recording; --overwrite replaces it)')
    foreign = [e.name for e in entries
               if not (e.is_file() and (e.suffix == '.mcap' or e.name in _BAG_FILE_NAMES
                                        or e.name.endswith('.repair-tmp')))]
    if foreign:
        raise BagError(f'--overwrite: {p} is not a bag folder (it holds {foreign[0]!r}); '
                       'not deleting it')
    for e in entries:
        e.unlink()
    return p


# --------------------------------------------------------------------------------------
# QoS <-> rosbag2 YAML (metadata version 9: policies as lowercase strings)
# --------------------------------------------------------------------------------------

# rmw enum value -> rmw_qos_*_policy_to_str() text (rosbag2_storage/qos.cpp, version >= 9).
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
                4: 'best_available'}
_DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
               4: 'best_available'}
_LIVELINESS = {0: 'system_default', 1: 'automatic', 3: 'manual_by_topic', 4: 'unknown',
               5: 'best_available'}
_POLICIES = {'history': _HISTORY, 'reliability': _RELIABILITY,
             'durability': _DURABILITY, 'liveliness': _LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
_QOS_KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan',
             'liveliness', 'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def _policy_str(kind: str, value: Any) -> str:
    table = _POLICIES[kind]
    if isinstance(value, str):
        text = value.strip().lower()
        if text in table.values():
            return text
        raise BagError(f'unknown QoS {kind} policy {value!r}')
    try:
        return table[int(value)]
    except (KeyError, TypeError, ValueError):
        raise BagError(f'unknown QoS {kind} policy {value!r}') from None


def _policy_int(kind: str, value: Any) -> int:
    table = _POLICIES[kind]
    if isinstance(value, str):
        for num, text in table.items():
            if text == value.strip().lower():
                return num
        return 3 if kind != 'liveliness' else 4  # unknown
    return int(value)


def _duration_dict(value: Any) -> dict[str, int]:
    """Return ``{sec, nsec}`` from an rclpy Duration, int ns, float s or ``{sec, nsec}``."""
    if isinstance(value, Mapping):
        return {'sec': int(value['sec']), 'nsec': int(value['nsec'])}
    if hasattr(value, 'nanoseconds'):
        ns = int(value.nanoseconds)
    elif isinstance(value, float):
        ns = int(round(value * 1e9))
    else:
        ns = int(value)
    return {'sec': ns // 1_000_000_000, 'nsec': ns % 1_000_000_000}


def qos_profiles_to_dicts(profiles: Iterable[Any]) -> list[dict[str, Any]]:
    """Convert rclpy ``QoSProfile`` objects (or dicts) to rosbag2 v9 QoS dicts.

    Parameters
    ----------
    profiles
        ``rclpy.qos.QoSProfile`` instances or mappings with the rosbag2 keys; policy values
        may be enums, ints or strings, durations rclpy ``Duration``, ns ints or ``{sec, nsec}``.

    Returns
    -------
    list of dict
        Ordered like rosbag2: history, depth, reliability, durability, deadline, lifespan,
        liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions.
    """
    out: list[dict[str, Any]] = []
    for prof in profiles:
        if isinstance(prof, Mapping):
            get = prof.get
        else:
            def get(key: str, default: Any = None, _p: Any = prof) -> Any:
                return getattr(_p, key, default)
        dct: dict[str, Any] = {
            'history': _policy_str('history', get('history', 3)),
            'depth': int(get('depth', 0) or 0),
            'reliability': _policy_str('reliability', get('reliability', 3)),
            'durability': _policy_str('durability', get('durability', 3)),
            'deadline': _duration_dict(get('deadline', 0)),
            'lifespan': _duration_dict(get('lifespan', 0)),
            'liveliness': _policy_str('liveliness', get('liveliness', 4)),
            'liveliness_lease_duration': _duration_dict(get('liveliness_lease_duration', 0)),
            'avoid_ros_namespace_conventions': bool(get('avoid_ros_namespace_conventions',
                                                        False)),
        }
        out.append(dct)
    return out


def qos_profile_to_yaml(profiles: Iterable[Any]) -> str:
    """Serialize QoS profiles as rosbag2 Jazzy's ``offered_qos_profiles`` channel metadata.

    Byte-for-byte what ``rosbag2_storage::serialize_rclcpp_qos_vector`` (yaml-cpp
    ``YAML::Dump``, metadata version 9) emits: a block sequence, policies as strings,
    durations as ``{sec, nsec}``, no trailing newline; ``[]`` for no profiles.
    """
    dcts = qos_profiles_to_dicts(profiles)
    if not dcts:
        return '[]'
    lines: list[str] = []
    for dct in dcts:
        first = True
        for key in _QOS_KEYS:
            prefix = '- ' if first else '  '
            first = False
            val = dct[key]
            if key in _DURATIONS:
                lines.append(f'{prefix}{key}:')
                lines.append(f'    sec: {val["sec"]}')
                lines.append(f'    nsec: {val["nsec"]}')
            elif isinstance(val, bool):
                lines.append(f'{prefix}{key}: {"true" if val else "false"}')
            else:
                lines.append(f'{prefix}{key}: {val}')
    return '\n'.join(lines)


def qos_profiles_from_yaml(text: str | list | None) -> list[dict[str, Any]]:
    """Parse ``offered_qos_profiles`` (v8 integer or v9 string form) into v9 dicts.

    Returns an empty list for empty input; raises :class:`BagError` on malformed YAML.
    """
    if not text:
        return []
    try:
        items = yaml.safe_load(text) if isinstance(text, str) else text
    except yaml.YAMLError as exc:
        raise BagError(f'malformed offered_qos_profiles YAML: {str(exc).splitlines()[0]}') \
            from None
    if not items:
        return []
    if not isinstance(items, list) or not all(isinstance(x, Mapping) for x in items):
        raise BagError('malformed offered_qos_profiles: expected a list of QoS mappings')
    try:
        return qos_profiles_to_dicts(items)
    except (KeyError, TypeError, ValueError) as exc:
        raise BagError(f'malformed offered_qos_profiles entry: {exc}') from None


def qos_dict_to_ints(dct: Mapping[str, Any]) -> dict[str, Any]:
    """Return a v9 QoS dict with policies as rmw integers and durations as ns."""
    out = dict(dct)
    for kind in _POLICIES:
        out[kind] = _policy_int(kind, dct[kind])
    for key in _DURATIONS:
        d = dct[key]
        out[key] = min(int(d['sec']) * 1_000_000_000 + int(d['nsec']), _INFINITE_NS)
    return out


# --------------------------------------------------------------------------------------
# Message definitions (.msg text with dependencies, as rosbag2_storage_mcap builds them)
# --------------------------------------------------------------------------------------

_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})


def _split_type_name(type_name: str) -> tuple[str, str]:
    parts = type_name.strip().split('/')
    if len(parts) == 3 and parts[1] in ('msg', 'srv', 'action'):
        return parts[0], parts[2]
    if len(parts) == 2 and all(parts):
        return parts[0], parts[1]
    raise BagError(f"message type name {type_name!r} is not of the form 'pkg/msg/Type'")


def _field_base_type(token: str) -> str:
    """Strip array (``[]``, ``[N]``, ``[<=N]``) and string bound (``<=N``) suffixes."""
    base = token.split('[', 1)[0]
    return base.split('<=', 1)[0]


def msg_dependencies(text: str, package: str) -> list[str]:
    """Return the sorted, unique ``pkg/Type`` names a ``.msg`` text refers to.

    Comments, blank lines and constants are ignored, ``Header`` means ``std_msgs/Header``
    and a bare ``Type`` refers to ``package/Type``.
    """
    deps: set[str] = set()
    for raw_line in text.splitlines():
        line = raw_line.strip()
        if not line or line.startswith('#'):
            continue
        token = line.split(None, 1)[0]
        base = _field_base_type(token)
        if not base or base in _PRIMITIVES:
            continue
        parts = base.split('/')
        if len(parts) == 1:
            deps.add('std_msgs/Header' if base == 'Header' else f'{package}/{base}')
        elif len(parts) == 2:
            deps.add(base)
        elif len(parts) == 3:
            deps.add(f'{parts[0]}/{parts[2]}')
        else:
            raise BagError(f'cannot parse field type {token!r} in a {package} message')
    return sorted(deps)


def _find_msg_file(package: str, name: str) -> Path:
    prefixes = [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if p]
    # ROS 2 wheels from PyPI install share/<pkg>/msg into the interpreter's prefix.
    prefixes.append(sys.prefix)
    for prefix in prefixes:
        candidate = Path(prefix) / 'share' / package / 'msg' / f'{name}.msg'
        if candidate.is_file():
            return candidate
    raise BagError(
        f'no definition {package}/msg/{name}.msg under AMENT_PREFIX_PATH='
        f'{os.environ.get("AMENT_PREFIX_PATH", "")!r}')


def message_definition(type_name: str) -> str:
    """Build the ``ros2msg`` schema text for ``type_name`` the way rosbag2 does.

    The type's ``.msg`` text, then for each dependency (depth first, deduplicated, sorted
    like rosbag2's ``std::set``) a line of 80 ``=``, ``MSG: pkg/Type`` and its text.
    Definitions are looked up as ``$AMENT_PREFIX_PATH/share/<pkg>/msg/<Type>.msg``.

    Raises
    ------
    BagError
        If the name is malformed or a definition file is missing.
    """
    seen: set[str] = set()
    texts: dict[str, str] = {}

    def load(full: str) -> str:
        if full not in texts:
            pkg, name = _split_type_name(full)
            texts[full] = _find_msg_file(pkg, name).read_text(encoding='utf-8')
        return texts[full]

    def append(full: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f'message definition of {type_name} nests deeper than 50 levels')
        text = load(full)
        pkg, _ = _split_type_name(full)
        result = text
        for dep in msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                result += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dep, depth + 1)
        return result

    pkg, name = _split_type_name(type_name)
    return append(f'{pkg}/{name}', 0)


# --------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------

@dataclass
class _Topic:
    name: str
    type_name: str
    qos_yaml: str
    type_hash: str
    channel_id: int
    count: int = 0
    durable_count: int = 0


def _one_line(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


class Rosbag2Writer:
    """Write a rosbag2 (Jazzy, metadata v9) MCAP bag folder.

    Parameters
    ----------
    bag_dir
        Bag folder to create; it must not exist or be empty.
    name
        Base file name; the data file is ``<name>_0.mcap``. Defaults to the folder name.
    compression
        ``'zstd'`` (default), ``'lz4'`` or ``'none'`` chunk compression.
    chunk_size
        Uncompressed chunk size in bytes that closes a chunk.
    flush_period_s
        Data reaches the disk (chunk closed, file flushed and fsynced) at least this often
        while :meth:`write` or :meth:`maybe_flush` is being called [s of wall time].
    flush_log_period_s
        ... and before the unflushed messages span this much log time [s of message time]
        (``None``: no such bound). Bounds the loss of a crash or a full disk in message
        (e.g. simulated) time, whatever the recording speed.
    flush_bytes
        ... and before the unflushed message data exceeds this many bytes [B] (``None``:
        no such bound).
    overwrite
        Replace an existing bag in ``bag_dir`` (see :func:`prepare_bag_dir`).
    reserve_bytes
        Disk space held back while recording [B] (see :data:`RESERVE_BYTES`); 0: none.

    Raises
    ------
    BagError
        If the folder cannot be created or written (one-line reason).

    Notes
    -----
    A writer killed with SIGKILL, or stopped by a full disk, leaves every message up to its
    last flush readable; the messages after it span less than ``flush_log_period_s`` of log
    time, less than ``flush_bytes`` of message data and less than ``flush_period_s`` of wall
    time. :func:`repair_bag` turns such a prefix back into a complete bag.
    """

    def __init__(self, bag_dir: str | os.PathLike[str], *, name: str | None = None,
                 compression: str = 'zstd', chunk_size: int = 1024 * 1024,
                 flush_period_s: float = 1.0,
                 flush_log_period_s: float | None = FLUSH_LOG_PERIOD_S,
                 flush_bytes: int | None = FLUSH_BYTES, overwrite: bool = False,
                 reserve_bytes: int = RESERVE_BYTES,
                 _file_name: str | None = None, _exist_ok: bool = False) -> None:
        self.bag_dir = Path(bag_dir)
        comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}.get(compression)
        if comp is None:
            raise BagError(f"unknown compression {compression!r} (use 'zstd', 'lz4' or 'none')")
        if not flush_period_s > 0:
            raise BagError(f'flush_period_s must be > 0, got {flush_period_s}')
        if flush_log_period_s is not None and not flush_log_period_s > 0:
            raise BagError(f'flush_log_period_s must be > 0 or None, got {flush_log_period_s}')
        if flush_bytes is not None and not flush_bytes > 0:
            raise BagError(f'flush_bytes must be > 0 or None, got {flush_bytes}')
        base = name if name else (self.bag_dir.resolve().name or 'rosbag2')
        self.file_name = _file_name or f'{base}_0.mcap'
        self._relative_name = self.file_name
        self.mcap_path = self.bag_dir / self.file_name
        self.flush_period_s = float(flush_period_s)
        self._flush_log_ns = (None if flush_log_period_s is None
                              else max(1, int(round(flush_log_period_s * 1e9))))
        self._flush_bytes = None if flush_bytes is None else int(flush_bytes)
        self._pending_first_ns: int | None = None   # log time of the first unflushed message
        self._pending_bytes = 0                      # message bytes since the last flush
        self._offered = 0                            # write() calls for a known topic
        self._failed_at_ns: int | None = None
        self._schema_records: list[Schema] = []
        self._channel_records: list[Channel] = []
        self._reserve = self.bag_dir / RESERVE_NAME if reserve_bytes > 0 else None
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._durable_start_end: tuple[int | None, int | None] = (None, None)
        self._closed = False
        self._error: BagError | None = None
        self._durable_offset = 0
        try:
            if _exist_ok:
                self.bag_dir.mkdir(parents=True, exist_ok=True)
            else:
                prepare_bag_dir(self.bag_dir, overwrite=overwrite)
                self.bag_dir.mkdir(parents=True, exist_ok=True)
            self._file = self._open_stream(self.mcap_path)
        except BagError:
            raise
        except OSError as exc:
            raise BagError(f'cannot create bag {self.mcap_path}: {_one_line(exc)}') from None
        self._writer = Writer(self._file, chunk_size=int(chunk_size), compression=comp,
                              enable_data_crcs=True)
        self._compression = {CompressionType.ZSTD: 'zstd', CompressionType.LZ4: 'lz4'}.get(
            comp, '')
        try:
            self._writer.start(profile='ros2', library='auv_msgs_util rosbag2_mcap')
            self._sync()
            if self._reserve is not None:
                with open(self._reserve, 'wb') as fh:
                    fh.write(bytes(int(reserve_bytes)))   # real blocks, not a sparse file
                    fh.flush()
                    os.fsync(fh.fileno())
        except OSError as exc:
            self._file.close()
            self._release_reserve()
            raise BagError(f'cannot write bag {self.mcap_path}: {_one_line(exc)}') from None
        self._last_flush = time.monotonic()

    # -- hooks ---------------------------------------------------------------------------
    def _open_stream(self, path: Path) -> Any:
        """Open the data file (overridable, e.g. to inject I/O faults in tests)."""
        return open(path, 'xb' if not path.exists() else 'wb')

    # -- context manager -----------------------------------------------------------------
    def __enter__(self) -> Rosbag2Writer:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- API -----------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type name of the registered topics."""
        return {t.name: t.type_name for t in self._topics.values()}

    def message_counts(self) -> dict[str, int]:
        """Messages accepted so far per topic."""
        return {t.name: t.count for t in self._topics.values()}

    @property
    def error(self) -> BagError | None:
        """The I/O error that stopped this writer, if any."""
        return self._error

    @property
    def messages_offered(self) -> int:
        """Messages passed to :meth:`write` (the bag holds all of them unless it failed)."""
        return self._offered

    @property
    def messages_kept(self) -> int:
        """Messages the bag holds (after a failure: those up to the last durable flush)."""
        if self._error is not None:
            return sum(t.durable_count for t in self._topics.values())
        return sum(t.count for t in self._topics.values())

    def add_topic(self, topic: str, type_name: str, schema_text: str | None = None,
                  qos_profiles_yaml: str = '', type_hash: str = '') -> int:
        """Register a topic (idempotent) and return its MCAP channel id.

        Parameters
        ----------
        topic
            Fully qualified topic name, e.g. ``/sonar/range``.
        type_name
            ``pkg/msg/Type``.
        schema_text
            ``ros2msg`` definition; built with :func:`message_definition` when ``None``.
        qos_profiles_yaml
            ``offered_qos_profiles`` text, see :func:`qos_profile_to_yaml`.
        type_hash
            ``RIHS01_<hex>`` type hash, stored as ``topic_type_hash``.
        """
        with self._lock:
            self._check_open()
            existing = self._topics.get(topic)
            if existing is not None:
                return existing.channel_id
            _split_type_name(type_name)
            if type_name not in self._schemas:
                if schema_text is None:
                    schema_text = message_definition(type_name)
                data = schema_text.encode('utf-8')
                self._schemas[type_name] = self._writer.register_schema(
                    name=type_name, encoding='ros2msg', data=data)
                self._schema_records.append(Schema(id=self._schemas[type_name], name=type_name,
                                                   encoding='ros2msg', data=data))
            metadata = {'offered_qos_profiles': qos_profiles_yaml or '',
                        'topic_type_hash': type_hash or ''}
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding='cdr', schema_id=self._schemas[type_name],
                metadata=metadata)
            self._channel_records.append(Channel(
                id=channel_id, topic=topic, message_encoding='cdr',
                schema_id=self._schemas[type_name], metadata=metadata))
            self._topics[topic] = _Topic(topic, type_name, qos_profiles_yaml or '',
                                         type_hash or '', channel_id)
            return channel_id

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one CDR-serialized message.

        Parameters
        ----------
        topic
            A topic registered with :meth:`add_topic`.
        data
            CDR bytes (``rclpy.serialization.serialize_message`` or a raw subscription).
        log_time_ns
            Receive time [ns].
        publish_time_ns
            Send time [ns]; defaults to ``log_time_ns``.
        sequence
            Optional publisher sequence number.

        Raises
        ------
        BagError
            Unknown topic, writer closed, or an I/O error (e.g. disk full) that stopped it.
        """
        with self._lock:
            if self._closed or self._error is not None:
                self._check_open()
            info = self._topics.get(topic)
            if info is None:
                raise BagError(f'topic {topic!r} was not added to the bag before writing')
            if publish_time_ns is None:
                publish_time_ns = log_time_ns
            self._offered += 1
            try:
                self._writer.add_message(info.channel_id, int(log_time_ns), data,
                                         int(publish_time_ns), sequence & 0xFFFFFFFF)
            except OSError as exc:
                self._failed_at_ns = int(log_time_ns)
                self._fail(exc)
            info.count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = int(log_time_ns)
            if self._end_ns is None or log_time_ns > self._end_ns:
                self._end_ns = int(log_time_ns)
            if self._pending_first_ns is None:
                self._pending_first_ns = int(log_time_ns)
            self._pending_bytes += len(data)
            if (time.monotonic() - self._last_flush >= self.flush_period_s
                    or (self._flush_log_ns is not None
                        and log_time_ns - self._pending_first_ns >= self._flush_log_ns)
                    or (self._flush_bytes is not None
                        and self._pending_bytes >= self._flush_bytes)):
                self._failed_at_ns = int(log_time_ns)
                self._flush_locked()

    def maybe_flush(self) -> None:
        """Flush if ``flush_period_s`` elapsed since the last flush (call from a timer)."""
        with self._lock:
            if self._closed or self._error is not None:
                return
            if time.monotonic() - self._last_flush >= self.flush_period_s:
                self._flush_locked()

    def flush(self) -> None:
        """Close the current chunk, flush and fsync the data file."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self) -> None:
        """Finish the MCAP (summary, statistics, rosbag2 metadata) and write metadata.yaml.

        Idempotent. After an I/O failure it keeps the durable prefix and re-raises nothing.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._error is not None:
                self._close_after_failure()
                return
            try:
                meta = self._bag_metadata()
                self._writer.add_metadata(
                    'rosbag2', {'serialized_metadata': _yaml_dump(meta)})
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self._file.close()
                _write_metadata_yaml(self.bag_dir, meta)
                self._release_reserve()
            except OSError as exc:
                self._error = BagError(
                    f'I/O error finishing bag {self.mcap_path}: {_one_line(exc)}')
                self._close_after_failure()
                raise self._error from None

    # -- internals -----------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._error is not None:
            raise self._error
        if self._closed:
            raise BagError(f'bag {self.mcap_path} is already closed')

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())
        self._durable_offset = self._file.tell()
        for t in self._topics.values():
            t.durable_count = t.count
        self._durable_start_end = (self._start_ns, self._end_ns)

    def _flush_locked(self) -> None:
        try:
            self._writer.flush()
            self._sync()
        except OSError as exc:
            if self._failed_at_ns is None:
                self._failed_at_ns = self._end_ns
            self._fail(exc)
        self._last_flush = time.monotonic()
        self._pending_first_ns = None
        self._pending_bytes = 0
        self._failed_at_ns = None

    def _fail(self, exc: OSError) -> None:
        what = 'disk full (ENOSPC)' if exc.errno == errno.ENOSPC else 'I/O error'
        kept = sum(t.durable_count for t in self._topics.values())
        start, durable_end = self._durable_start_end
        start = self._start_ns if start is None else start
        origin = start if start is not None else self._failed_at_ns
        stopped = '' if self._failed_at_ns is None or origin is None else \
            f' at {(self._failed_at_ns - origin) * 1e-9:.3f} s of log time (from the first ' \
            'message)'
        span = '' if durable_end is None or start is None else \
            f', those up to {(durable_end - start) * 1e-9:.3f} s'
        self._error = BagError(
            f'{what} writing {self.mcap_path}: {_one_line(exc)}; recording stopped{stopped}; '
            f'the bag keeps {kept} of the {self._offered} messages written{span}')
        raise self._error from None

    def _release_reserve(self) -> None:
        if self._reserve is not None:
            try:
                self._reserve.unlink(missing_ok=True)
            except OSError:
                pass

    def _close_after_failure(self) -> None:
        """Cut the file back to the last durable flush and complete it in place (summary,
        metadata.yaml) with the space of the reserve; if that fails, leave the prefix for
        :func:`repair_bag`."""
        self._release_reserve()
        try:
            self._file.truncate(self._durable_offset)
        except (OSError, ValueError):
            pass
        try:
            self._file.close()
        except (OSError, ValueError):
            pass
        try:
            fd = os.open(self.mcap_path, os.O_WRONLY)
            try:
                os.ftruncate(fd, self._durable_offset)
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError:
            pass
        for t in self._topics.values():
            t.count = t.durable_count
        self._start_ns, self._end_ns = self._durable_start_end
        meta = self._bag_metadata()
        try:
            finish_prefix(self.mcap_path, self._durable_offset, schemas=self._schema_records,
                          channels=self._channel_records,
                          channel_counts={t.channel_id: t.count
                                          for t in self._topics.values()},
                          start_ns=self._start_ns or 0, end_ns=self._end_ns or 0,
                          metadata={'rosbag2': {'serialized_metadata': _yaml_dump(meta)}})
            _write_metadata_yaml(self.bag_dir, meta)
            note = 'the kept prefix was completed in place'
        except OSError as exc:
            note = (f'completing the kept prefix failed ({_one_line(exc)}): free space, then '
                    f'run auv-servo bag repair {self.bag_dir}')
        if self._error is not None:
            self._error = BagError(f'{self._error}; {note}')

    def _bag_metadata(self) -> dict[str, Any]:
        start = self._start_ns or 0
        duration = (self._end_ns - start) if self._end_ns is not None else 0
        total = sum(t.count for t in self._topics.values())
        return _bag_metadata_dict(
            topics=[(t.name, t.type_name, t.qos_yaml, t.type_hash, t.count)
                    for t in self._topics.values()],
            start_ns=start, duration_ns=duration, message_count=total,
            file_name=self._relative_name, compression=self._compression)


def _bag_metadata_dict(*, topics: Sequence[tuple[str, str, str, str, int]], start_ns: int,
                       duration_ns: int, message_count: int, file_name: str,
                       compression: str) -> dict[str, Any]:
    """rosbag2 BagMetadata v9 (the node under ``rosbag2_bagfile_information``)."""
    return {
        'version': METADATA_VERSION,
        'storage_identifier': 'mcap',
        'duration': {'nanoseconds': int(duration_ns)},
        'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
        'message_count': int(message_count),
        'topics_with_message_count': [
            {'topic_metadata': {
                'name': name,
                'type': type_name,
                'serialization_format': 'cdr',
                'offered_qos_profiles': qos_profiles_from_yaml(qos),
                'type_description_hash': type_hash},
             'message_count': int(count)}
            for name, type_name, qos, type_hash, count in topics],
        # MCAP chunk compression is storage-internal: rosbag2 records no bag compression.
        'compression_format': '',
        'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name,
                   'starting_time': {'nanoseconds_since_epoch': int(start_ns)},
                   'duration': {'nanoseconds': int(duration_ns)},
                   'message_count': int(message_count)}],
        'custom_data': {},
        'ros_distro': ROS_DISTRO,
    }


def _yaml_dump(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False,
                          allow_unicode=True)


def _write_metadata_yaml(bag_dir: Path, meta: Mapping[str, Any]) -> None:
    path = bag_dir / 'metadata.yaml'
    tmp = bag_dir / 'metadata.yaml.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(_yaml_dump({'rosbag2_bagfile_information': dict(meta)}))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------
# Reader (strict) and prefix scanner (tolerant)
# --------------------------------------------------------------------------------------

class BagMessage(NamedTuple):
    """One recorded message."""

    topic: str
    type_name: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int


@dataclass
class TopicInfo:
    """Per-topic summary of a bag."""

    name: str
    type_name: str
    message_count: int
    offered_qos_profiles: str
    type_hash: str
    schema_text: str


@dataclass
class BagInfo:
    """Summary of a bag (see :func:`read_bag_info`)."""

    path: Path
    mcap_files: list[Path]
    topics: dict[str, TopicInfo]
    message_count: int
    start_ns: int
    end_ns: int
    profile: str
    complete: bool
    rosbag2_metadata: dict[str, Any] | None = None

    @property
    def duration_ns(self) -> int:
        """End minus start log time [ns]."""
        return max(0, self.end_ns - self.start_ns)


@dataclass
class _Msg:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class _Scan:
    """Result of scanning one MCAP file."""

    profile: str = ''
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    messages: list[_Msg] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    statistics: Statistics | None = None
    complete: bool = False
    good_offset: int = 0
    problem: str = ''
    chunk_count: int = 0
    counts: dict[int, int] = field(default_factory=dict)     # messages per channel id
    # Streaming mode (``on_channel`` given): messages are not collected; each channel's
    # handler ``on_channel(channel, schema)`` returned, if any, gets ``(cdr, log_time_ns)``.
    on_channel: Any = None
    handlers: dict[int, Any] = field(default_factory=dict)
    progress: Any = None                                      # progress(n_bytes) per chunk


def _register_channel(scan: _Scan, ch: Channel) -> None:
    scan.channels[ch.id] = ch
    if ch.id not in scan.counts:
        scan.counts[ch.id] = 0
        if scan.on_channel is not None:
            scan.handlers[ch.id] = scan.on_channel(ch, scan.schemas.get(ch.schema_id))


class _Corrupt(Exception):
    pass


class _StrictStream(ReadDataStream):
    """ReadDataStream that refuses short reads."""

    def read(self, length: int) -> bytes:
        data = super().read(length)
        if len(data) != length:
            raise _Corrupt('record body ends early')
        return data


def _body_stream(body: bytes) -> _StrictStream:
    return _StrictStream(io.BytesIO(body))


_MSG_HDR = struct.Struct('<HIQQ')
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
_REC_HDR = struct.Struct('<BQ')


def _parse_chunk_records(data: bytes, scan: _Scan, *, strict: bool,
                         want_data: bool = True) -> tuple[int, int, int]:
    """Parse a decompressed chunk; return (messages, lowest and highest log time)."""
    pos, n = 0, len(data)
    count, lo, hi = 0, -1, -1
    counts, handlers, streaming = scan.counts, scan.handlers, scan.on_channel is not None
    append = scan.messages.append
    unpack_rec, unpack_msg = _REC_HDR.unpack_from, _MSG_HDR.unpack_from
    while pos < n:
        if pos + 9 > n:
            raise _Corrupt('chunk ends inside a record header')
        opcode, length = unpack_rec(data, pos)
        start, end = pos + 9, pos + 9 + length
        if end > n:
            raise _Corrupt('chunk record overruns its chunk')
        if opcode == Opcode.MESSAGE:
            if length < 22:
                raise _Corrupt('message record too short')
            cid, seq, log_t, pub_t = unpack_msg(data, start)
            if cid not in counts:
                raise _Corrupt(f'message refers to unknown channel {cid}')
            counts[cid] += 1
            count += 1
            if lo < 0 or log_t < lo:
                lo = log_t
            if log_t > hi:
                hi = log_t
            if streaming:
                handler = handlers.get(cid)
                if handler is not None:
                    handler(data[start + 22:end], log_t)
            else:
                append(_Msg(cid, seq, log_t, pub_t,
                            bytes(data[start + 22:end]) if want_data else b''))
        elif opcode == Opcode.SCHEMA:
            sch = Schema.read(_body_stream(data[start:end]))
            scan.schemas[sch.id] = sch
        elif opcode == Opcode.CHANNEL:
            ch = Channel.read(_body_stream(data[start:end]))
            if strict and ch.schema_id and ch.schema_id not in scan.schemas:
                raise _Corrupt(f'channel {ch.id} refers to unknown schema {ch.schema_id}')
            _register_channel(scan, ch)
        elif strict:
            raise _Corrupt(f'unexpected record opcode {opcode:#x} inside a chunk')
        pos = end
    return count, lo, hi


def _decompress(compression: str, payload: bytes, size: int) -> bytes:
    if compression == 'zstd':
        return zstandard.ZstdDecompressor().decompress(payload, max_output_size=size)
    if compression == '':
        return payload
    if compression == 'lz4':
        try:
            import lz4.frame  # type: ignore[import-not-found]
        except ImportError:
            raise _Corrupt('lz4-compressed chunk but the lz4 module is not installed') \
                from None
        return lz4.frame.decompress(payload)
    raise _Corrupt(f'unsupported chunk compression {compression!r}')


def _scan_mcap(path: Path, *, strict: bool, want_data: bool = True,
               on_channel: Any = None, progress: Any = None) -> _Scan:
    """Scan an MCAP file record by record.

    ``strict``: every inconsistency raises :class:`BagError`, the summary must be present
    and all CRCs must match. Otherwise stop at the first bad or incomplete record and
    report the readable prefix in ``good_offset`` and ``problem``. With ``on_channel`` the
    messages are streamed to per-channel handlers instead of collected (see :class:`_Scan`);
    this is the one MCAP parser of the project, :mod:`auv_msgs_util.analysis` streams too.
    """
    scan = _Scan(on_channel=on_channel, progress=progress)
    try:
        fh = open(path, 'rb')
    except FileNotFoundError:
        raise BagError(f'bag file not found: {path}') from None
    except OSError as exc:
        raise BagError(f'cannot open bag file {path}: {_one_line(exc)}') from None
    with fh:
        size = os.fstat(fh.fileno()).st_size
        if size < len(MCAP_MAGIC) or fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise BagError(f'{path} is not an MCAP file (bad magic bytes)')
        buf: Any = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            _scan_buffer(buf, size, scan, strict=strict, want_data=want_data, path=path)
        finally:
            buf.close()
    return scan


def _scan_buffer(buf: Any, size: int, scan: _Scan, *, strict: bool, want_data: bool,
                 path: Path) -> None:
    pos = len(MCAP_MAGIC)
    scan.good_offset = pos
    seen_header = False
    summary_start_pos: int | None = None
    stat_checked_counts: dict[int, int] = {}
    chunk_offsets: list[int] = []
    chunk_index_offsets: list[int] = []
    try:
        while True:
            if pos + 9 > size:
                raise _Corrupt('file ends inside a record header (truncated)')
            opcode, length = _REC_HDR.unpack_from(buf, pos)
            start, end = pos + 9, pos + 9 + length
            if end > size:
                raise _Corrupt(f'record at byte {pos} overruns the end of the file '
                               '(truncated)')
            if not seen_header:
                if opcode != Opcode.HEADER:
                    raise _Corrupt('first record is not an MCAP header')
                hdr = Header.read(_body_stream(buf[start:end]))
                scan.profile = hdr.profile
                if strict and hdr.profile != 'ros2':
                    raise _Corrupt(f"MCAP profile is {hdr.profile!r}, expected 'ros2'")
                seen_header = True
            elif opcode == Opcode.CHUNK:
                body = buf[start:end]
                if length < 40:
                    raise _Corrupt('chunk record too short')
                t0, t1, usize, ucrc = struct.unpack_from('<QQQI', body, 0)
                (clen,) = struct.unpack_from('<I', body, 28)
                if 32 + clen + 8 > length:
                    raise _Corrupt('chunk header is inconsistent')
                comp = bytes(body[32:32 + clen]).decode('utf-8')
                (dlen,) = struct.unpack_from('<Q', body, 32 + clen)
                if 40 + clen + dlen != length:
                    raise _Corrupt('chunk payload size does not match its record')
                payload = body[40 + clen:]
                try:
                    data = _decompress(comp, payload, usize)
                except zstandard.ZstdError as exc:
                    raise _Corrupt(f'chunk does not decompress ({exc})') from None
                if len(data) != usize:
                    raise _Corrupt('chunk decompresses to the wrong size')
                if ucrc and zlib.crc32(data) != ucrc:
                    raise _Corrupt(f'chunk CRC mismatch at byte {pos}')
                count, lo, hi = _parse_chunk_records(data, scan, strict=strict,
                                                     want_data=want_data)
                if strict and count and (lo != t0 or hi != t1):
                    raise _Corrupt('chunk time range does not match its messages')
                scan.chunk_count += 1
                chunk_offsets.append(pos)
                if scan.progress is not None:
                    scan.progress(end - pos)
            elif opcode == Opcode.MESSAGE:
                if length < 22:
                    raise _Corrupt('message record too short')
                cid, seq, log_t, pub_t = _MSG_HDR.unpack_from(buf, start)
                if cid not in scan.counts:
                    raise _Corrupt(f'message refers to unknown channel {cid}')
                scan.counts[cid] += 1
                if scan.on_channel is not None:
                    handler = scan.handlers.get(cid)
                    if handler is not None:
                        handler(bytes(buf[start + 22:end]), log_t)
                else:
                    scan.messages.append(_Msg(cid, seq, log_t, pub_t,
                                              bytes(buf[start + 22:end]) if want_data
                                              else b''))
            elif opcode == Opcode.SCHEMA:
                sch = Schema.read(_body_stream(buf[start:end]))
                if summary_start_pos is None or sch.id not in scan.schemas:
                    scan.schemas[sch.id] = sch
                elif strict and scan.schemas[sch.id].data != sch.data:
                    raise _Corrupt(f'summary schema {sch.id} differs from the data section')
            elif opcode == Opcode.CHANNEL:
                ch = Channel.read(_body_stream(buf[start:end]))
                if strict and ch.schema_id and ch.schema_id not in scan.schemas:
                    raise _Corrupt(f'channel {ch.id} refers to unknown schema {ch.schema_id}')
                if summary_start_pos is None or ch.id not in scan.channels:
                    _register_channel(scan, ch)
                elif strict and (scan.channels[ch.id].topic != ch.topic
                                 or scan.channels[ch.id].metadata != ch.metadata):
                    raise _Corrupt(f'summary channel {ch.id} differs from the data section')
            elif opcode == Opcode.MESSAGE_INDEX:
                pass   # one entry per message: covered by the data-section CRC, not parsed
            elif opcode == Opcode.METADATA:
                md = Metadata.read(_body_stream(buf[start:end]))
                scan.metadata[md.name] = md.metadata
            elif opcode == Opcode.DATA_END:
                (crc,) = struct.unpack_from('<I', buf, start) if length >= 4 else (0,)
                if crc and zlib.crc32(buf[0:pos]) != crc:
                    raise _Corrupt('data section CRC mismatch (file is corrupted)')
                summary_start_pos = end
                scan.good_offset = pos
            elif opcode == Opcode.STATISTICS:
                scan.statistics = Statistics.read(_body_stream(buf[start:end]))
                stat_checked_counts = dict(scan.statistics.channel_message_counts)
            elif opcode == Opcode.CHUNK_INDEX:
                ci = ChunkIndex.read(_body_stream(buf[start:end]))
                chunk_index_offsets.append(ci.chunk_start_offset)
            elif opcode == Opcode.FOOTER:
                ft = Footer.read(_body_stream(buf[start:end]))
                if bytes(buf[end:end + 8]) != MCAP_MAGIC or end + 8 != size:
                    raise _Corrupt('missing or damaged closing magic after the footer')
                if ft.summary_crc:
                    s0 = ft.summary_start or pos
                    if zlib.crc32(buf[s0:pos + 25]) != ft.summary_crc:
                        raise _Corrupt('summary CRC mismatch (file is corrupted)')
                scan.complete = True
                break
            elif opcode in (Opcode.METADATA_INDEX, Opcode.ATTACHMENT,
                            Opcode.ATTACHMENT_INDEX, Opcode.SUMMARY_OFFSET):
                pass
            elif opcode == Opcode.HEADER or (strict and opcode < 0x80
                                             and opcode not in _KNOWN_OPCODES):
                raise _Corrupt(f'unexpected record opcode {opcode:#x} at byte {pos}')
            pos = end
            if summary_start_pos is None:
                scan.good_offset = pos
    except _Corrupt as exc:
        scan.problem = str(exc)
    except (McapError, struct.error, UnicodeDecodeError, ValueError, IndexError) as exc:
        scan.problem = f'malformed record at byte {pos}: {_one_line(exc)}'
    if not seen_header and not scan.problem:
        scan.problem = 'no MCAP header record'
    if strict:
        if scan.problem:
            raise BagError(f'{path} is corrupted or truncated: {scan.problem}')
        if scan.statistics is not None:
            if scan.statistics.message_count != sum(scan.counts.values()) or any(
                    stat_checked_counts.get(k, 0) != v for k, v in scan.counts.items() if v):
                raise BagError(f'{path} is corrupted: statistics do not match its messages')
        if chunk_index_offsets and sorted(chunk_index_offsets) != chunk_offsets:
            raise BagError(f'{path} is corrupted: chunk index does not match its chunks')


def _resolve_bag(path: str | os.PathLike[str]) -> tuple[Path, list[Path], dict | None]:
    """Return (bag dir or file, mcap files, parsed metadata.yaml or None)."""
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_file():
        return p, [p], None
    meta_path = p / 'metadata.yaml'
    if meta_path.is_file():
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding='utf-8'))
            info = doc['rosbag2_bagfile_information']
            if not isinstance(info['relative_file_paths'], list):
                raise TypeError('relative_file_paths must be a list of file names')
            files = [p / str(x) for x in info['relative_file_paths']]
        except (yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise BagError(f'{meta_path} is not valid rosbag2 metadata: '
                           f'{_one_line(exc)}') from None
        if info.get('storage_identifier') != 'mcap':
            raise BagError(f'{p} uses storage {info.get("storage_identifier")!r}, '
                           'only mcap is supported')
        for f in files:
            if not f.is_file():
                raise BagError(f'bag file listed in {meta_path} is missing: {f.name}')
        return p, files, info
    files = sorted(p.glob('*.mcap'))
    if not files:
        raise BagError(f'{p} contains no metadata.yaml and no .mcap file')
    return p, files, None


def _topic_infos(scan: _Scan) -> dict[str, TopicInfo]:
    counts: dict[int, int] = {}
    for m in scan.messages:
        counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
    out: dict[str, TopicInfo] = {}
    for cid, ch in scan.channels.items():
        sch = scan.schemas.get(ch.schema_id)
        prev = out.get(ch.topic)
        n = counts.get(cid, 0) + (prev.message_count if prev else 0)
        out[ch.topic] = TopicInfo(
            name=ch.topic, type_name=sch.name if sch else '', message_count=n,
            offered_qos_profiles=ch.metadata.get('offered_qos_profiles', ''),
            type_hash=ch.metadata.get('topic_type_hash', ''),
            schema_text=sch.data.decode('utf-8', 'replace') if sch else '')
    return out


def _check_rosbag2_metadata(path: Path, scan: _Scan, infos: Mapping[str, TopicInfo]) \
        -> dict[str, Any] | None:
    rec = scan.metadata.get('rosbag2')
    if rec is None:
        return None
    try:
        meta = yaml.safe_load(rec.get('serialized_metadata', ''))
        listed = {t['topic_metadata']['name']: int(t['message_count'])
                  for t in meta.get('topics_with_message_count') or []}
        total = int(meta['message_count'])
    except (yaml.YAMLError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise BagError(f'{path} has a corrupted rosbag2 metadata record: '
                       f'{_one_line(exc)}') from None
    actual = {k: v.message_count for k, v in infos.items()}
    if total != len(scan.messages) or any(actual.get(k, 0) != v for k, v in listed.items()):
        raise BagError(f'{path} is corrupted: rosbag2 metadata counts do not match messages')
    return meta


def read_bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summarize a bag folder or ``.mcap`` file (topics, types, counts, start/end [ns]).

    Raises
    ------
    BagError
        Missing, not MCAP, truncated or corrupted input (one-line reason).
    """
    root, files, meta = _resolve_bag(path)
    topics: dict[str, TopicInfo] = {}
    start, end, total, profile, complete = None, None, 0, '', True
    for f in files:
        scan = _scan_mcap(f, strict=True, want_data=False)
        infos = _topic_infos(scan)
        _check_rosbag2_metadata(f, scan, infos)
        profile = scan.profile
        complete = complete and scan.complete
        for name, ti in infos.items():
            if name in topics:
                topics[name].message_count += ti.message_count
            else:
                topics[name] = ti
        for m in scan.messages:
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        total += len(scan.messages)
    return BagInfo(path=root, mcap_files=files, topics=topics, message_count=total,
                   start_ns=start or 0, end_ns=end or 0, profile=profile, complete=complete,
                   rosbag2_metadata=meta)


def iter_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None) \
        -> Iterator[BagMessage]:
    """Return an iterator over a bag's messages in log-time order.

    The whole bag is validated before the first message is returned, so corrupt input
    (bit flips, truncation, not MCAP) raises :class:`BagError` here, not mid-iteration.

    Parameters
    ----------
    path
        Bag folder or ``.mcap`` file.
    topics
        Only these topics (all when ``None``).

    Returns
    -------
    iterator of BagMessage
        ``(topic, type_name, cdr_bytes, log_time_ns, publish_time_ns)``; ties keep file
        order.
    """
    _, files, _ = _resolve_bag(path)
    wanted = set(topics) if topics is not None else None
    streams: list[list[tuple[int, int, int, BagMessage]]] = []
    for fi, f in enumerate(files):
        scan = _scan_mcap(f, strict=True)
        _check_rosbag2_metadata(f, scan, _topic_infos(scan))
        names = {cid: (ch.topic, scan.schemas[ch.schema_id].name
                       if ch.schema_id in scan.schemas else '')
                 for cid, ch in scan.channels.items()}
        rows = []
        for i, m in enumerate(scan.messages):
            topic, type_name = names[m.channel_id]
            if wanted is not None and topic not in wanted:
                continue
            rows.append((m.log_time, fi, i,
                         BagMessage(topic, type_name, m.data, m.log_time, m.publish_time)))
        rows.sort(key=lambda r: (r[0], r[2]))
        streams.append(rows)
    merged = heapq.merge(*streams, key=lambda r: (r[0], r[1], r[2]))
    return (r[3] for r in merged)


# --------------------------------------------------------------------------------------
# Repair
# --------------------------------------------------------------------------------------

@dataclass
class RepairReport:
    """Outcome of :func:`repair_bag`."""

    mcap_path: Path
    was_complete: bool
    messages_recovered: int
    topic_counts: dict[str, int]
    bytes_discarded: int
    problem: str

    def __str__(self) -> str:
        state = 'already complete' if self.was_complete else 'repaired'
        extra = f' (discarded {self.bytes_discarded} bytes: {self.problem})' \
            if self.bytes_discarded else ''
        return f'{self.mcap_path}: {state}, {self.messages_recovered} messages{extra}'


def repair_bag(path: str | os.PathLike[str]) -> RepairReport:
    """Complete a bag whose writer died (e.g. SIGKILL) before writing its summary.

    Recovers every message from the intact records (a truncated or damaged trailing
    chunk is dropped), rewrites a complete MCAP (summary, statistics, ``rosbag2``
    metadata record) in place and writes ``metadata.yaml``.

    Parameters
    ----------
    path
        Bag folder (with or without ``metadata.yaml``) or a ``.mcap`` file.

    Raises
    ------
    BagError
        Input missing, not MCAP, or without a readable MCAP header.
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_dir():
        files = sorted(p.glob('*.mcap'))
        if len(files) != 1:
            raise BagError(f'{p} must contain exactly one .mcap file to repair, '
                           f'found {len(files)}')
        mcap_path, bag_dir = files[0], p
    else:
        mcap_path, bag_dir = p, p.parent
    scan = _scan_mcap(mcap_path, strict=False)
    if not scan.profile and scan.problem:
        raise BagError(f'{mcap_path} cannot be repaired: {scan.problem}')
    size = mcap_path.stat().st_size
    if scan.complete and not scan.problem:
        try:
            read_bag_info(mcap_path)
            strict_ok = True
        except BagError:
            strict_ok = False
        if strict_ok:
            infos = _topic_infos(scan)
            meta_ok = (bag_dir / 'metadata.yaml').is_file()
            if meta_ok:
                try:
                    _resolve_bag(bag_dir)        # a garbage metadata.yaml is rewritten too
                except BagError:
                    meta_ok = False
            if not meta_ok:
                _write_metadata_yaml(bag_dir, _metadata_from_scan(scan, infos, mcap_path.name))
            return RepairReport(mcap_path, True, len(scan.messages),
                                {k: v.message_count for k, v in infos.items()}, 0, '')
    tmp_name = mcap_path.name + '.repair-tmp'
    (bag_dir / tmp_name).unlink(missing_ok=True)
    writer = Rosbag2Writer(bag_dir, _file_name=tmp_name, _exist_ok=True,
                           flush_period_s=1e9, flush_log_period_s=None, flush_bytes=None,
                           reserve_bytes=0)
    writer._relative_name = mcap_path.name
    try:
        for cid, ch in sorted(scan.channels.items()):
            sch = scan.schemas.get(ch.schema_id)
            type_name = sch.name if sch else 'unknown/msg/Unknown'
            writer.add_topic(ch.topic, type_name,
                             schema_text=sch.data.decode('utf-8', 'replace') if sch else '',
                             qos_profiles_yaml=ch.metadata.get('offered_qos_profiles', ''),
                             type_hash=ch.metadata.get('topic_type_hash', ''))
        topic_of = {cid: ch.topic for cid, ch in scan.channels.items()}
        for m in scan.messages:
            writer.write(topic_of[m.channel_id], m.data, m.log_time, m.publish_time,
                         m.sequence)
        writer.close()
    except BaseException:
        try:
            writer._file.close()
        except Exception:  # noqa: BLE001 - best effort cleanup
            pass
        (bag_dir / tmp_name).unlink(missing_ok=True)
        raise
    os.replace(bag_dir / tmp_name, mcap_path)
    (bag_dir / RESERVE_NAME).unlink(missing_ok=True)   # left by a killed writer
    counts = writer.message_counts()
    return RepairReport(mcap_path, False, len(scan.messages), counts,
                        size - scan.good_offset, scan.problem or 'summary missing')


def _metadata_from_scan(scan: _Scan, infos: Mapping[str, TopicInfo], file_name: str) \
        -> dict[str, Any]:
    times = [m.log_time for m in scan.messages]
    start = min(times) if times else 0
    end = max(times) if times else 0
    return _bag_metadata_dict(
        topics=[(t.name, t.type_name, t.offered_qos_profiles, t.type_hash, t.message_count)
                for t in infos.values()],
        start_ns=start, duration_ns=end - start, message_count=len(times),
        file_name=file_name, compression='zstd')
