"""A rosbag2 (Jazzy) bag folder: the check before a new bag is written there and its
``metadata.yaml`` (BagMetadata version 9), shared by the writer and the repair."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from auv_msgs_util.bag_common import BagError
from auv_msgs_util.bag_qos import qos_profiles_from_yaml

__all__ = ['BAG_FILE_NAMES', 'METADATA_VERSION', 'RESERVE_NAME', 'ROS_DISTRO',
           'bag_metadata_dict', 'prepare_bag_dir', 'write_metadata_yaml', 'yaml_dump']

METADATA_VERSION = 9
ROS_DISTRO = 'jazzy'
#: The file in which a writer holds its free-space reserve while recording
#: (:data:`auv_msgs_util.bag_writer.RESERVE_BYTES`).
RESERVE_NAME = '.space_reserve'
#: Files of a bag folder besides its ``*.mcap`` files.
BAG_FILE_NAMES = ('metadata.yaml', 'metadata.yaml.tmp', RESERVE_NAME)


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
               if not (e.is_file() and (e.suffix == '.mcap' or e.name in BAG_FILE_NAMES
                                        or e.name.endswith('.repair-tmp')))]
    if foreign:
        raise BagError(f'--overwrite: {p} is not a bag folder (it holds {foreign[0]!r}); '
                       'not deleting it')
    for e in entries:
        e.unlink()
    return p


def bag_metadata_dict(*, topics: Sequence[tuple[str, str, str, str, int]], start_ns: int,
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


def yaml_dump(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False,
                          allow_unicode=True)


def write_metadata_yaml(bag_dir: Path, meta: Mapping[str, Any]) -> None:
    path = bag_dir / 'metadata.yaml'
    tmp = bag_dir / 'metadata.yaml.tmp'
    with open(tmp, 'w', encoding='utf-8') as fh:
        fh.write(yaml_dump({'rosbag2_bagfile_information': dict(meta)}))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
