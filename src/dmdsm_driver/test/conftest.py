"""Tests of this package: any ROS process they start runs loopback-only."""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
