"""Graph-level tests: every ROS process runs loopback-only."""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
