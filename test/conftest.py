"""Graph-level tests: every ROS process runs loopback-only."""

import os

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
# a domain of this test session's own: `dmdsm run` otherwise joins the user's (0 by default)
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 200))
