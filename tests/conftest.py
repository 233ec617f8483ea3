"""Test-process environment: an own ROS domain, localhost-only discovery, message definitions.

Every ROS test creates its own rclpy Context; this file makes sure no two test processes (or a
test process and a developer's graph) ever see each other.
"""

import os
import sys

os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 50))
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
os.environ.setdefault('MPLBACKEND', 'Agg')
