"""Tests of this package: any ROS process they start runs loopback-only."""

import os
import sys
from pathlib import Path

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# make ``dmdsm_driver`` importable from the source tree when the package is not installed
try:
    import dmdsm_driver  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
