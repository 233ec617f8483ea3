"""``ros2msg`` schema texts: a type's ``.msg`` with its dependencies, as rosbag2 builds them."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from auv_msgs_util.bag_common import BagError

__all__ = ['SEPARATOR', 'message_definition', 'msg_dependencies', 'split_type_name']

SEPARATOR = '=' * 80

# --------------------------------------------------------------------------------------
# Message definitions (.msg text with dependencies, as rosbag2_storage_mcap builds them)
# --------------------------------------------------------------------------------------

_PRIMITIVES = frozenset({
    'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16',
    'int32', 'uint32', 'int64', 'uint64', 'string', 'wstring'})


def split_type_name(type_name: str) -> tuple[str, str]:
    """``(package, Type)`` of ``pkg/msg/Type`` or ``pkg/Type``; :class:`BagError` else."""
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
            pkg, name = split_type_name(full)
            texts[full] = _find_msg_file(pkg, name).read_text(encoding='utf-8')
        return texts[full]

    def append(full: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f'message definition of {type_name} nests deeper than 50 levels')
        text = load(full)
        pkg, _ = split_type_name(full)
        result = text
        for dep in msg_dependencies(text, pkg):
            if dep not in seen:
                seen.add(dep)
                result += f'\n{SEPARATOR}\nMSG: {dep}\n' + append(dep, depth + 1)
        return result

    pkg, name = split_type_name(type_name)
    return append(f'{pkg}/{name}', 0)
