"""rosbag2-compatible MCAP bags without rosbag2 (pure Python, no rclpy at import).

A facade re-exporting the public names of the bag modules, so that existing callers keep
working; new code may import the module of the concern it uses:

- :mod:`auv_msgs_util.bag_common`: :class:`BagError`, the one error of the bag modules;
- :mod:`auv_msgs_util.bag_qos`: QoS profiles <-> ``offered_qos_profiles`` YAML;
- :mod:`auv_msgs_util.bag_msgdefs`: ``ros2msg`` schema texts (:func:`message_definition`);
- :mod:`auv_msgs_util.bag_writer`: :class:`Rosbag2Writer`, ``metadata.yaml``;
- :mod:`auv_msgs_util.mcap_scan`: the validating MCAP record scanner (strict / tolerant);
- :mod:`auv_msgs_util.bag_reader`: :func:`read_bag_info`, :func:`open_bag`,
  :func:`iter_messages` (streamed);
- :mod:`auv_msgs_util.bag_repair`: :func:`repair_bag`; :mod:`auv_msgs_util.mcap_finish`
  completes a prefix in place;
- :mod:`auv_msgs_util.cdr`: fixed-offset CDR field decoders.

All times are integer nanoseconds; durations given as floats are seconds.
"""

from __future__ import annotations

from auv_msgs_util.bag_common import MCAP_MAGIC, BagError
from auv_msgs_util.bag_msgdefs import SEPARATOR, message_definition, msg_dependencies
from auv_msgs_util.bag_qos import (qos_dict_to_ints, qos_profile_to_yaml, qos_profiles_from_yaml,
                                   qos_profiles_to_dicts)
from auv_msgs_util.bag_reader import (BagInfo, BagMessage, BagReader, MessageStream, TopicInfo,
                                      iter_messages, open_bag, read_bag_info)
from auv_msgs_util.bag_repair import RepairReport, repair_bag
from auv_msgs_util.bag_writer import (FLUSH_BYTES, FLUSH_LOG_PERIOD_S, METADATA_VERSION,
                                      RESERVE_BYTES, RESERVE_NAME, ROS_DISTRO, Rosbag2Writer,
                                      prepare_bag_dir)

__all__ = [
    'BagError',
    'BagInfo',
    'BagMessage',
    'BagReader',
    'FLUSH_BYTES',
    'FLUSH_LOG_PERIOD_S',
    'MCAP_MAGIC',
    'METADATA_VERSION',
    'MessageStream',
    'RESERVE_BYTES',
    'RESERVE_NAME',
    'ROS_DISTRO',
    'RepairReport',
    'Rosbag2Writer',
    'SEPARATOR',
    'TopicInfo',
    'iter_messages',
    'message_definition',
    'msg_dependencies',
    'open_bag',
    'prepare_bag_dir',
    'qos_dict_to_ints',
    'qos_profile_to_yaml',
    'qos_profiles_from_yaml',
    'qos_profiles_to_dicts',
    'read_bag_info',
    'repair_bag',
]
