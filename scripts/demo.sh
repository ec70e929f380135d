#!/usr/bin/env bash
# `make demo`: the main job on its embedded default. Runs what exists and says what does not.
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if python -c 'import dmdsm_bringup.graph' 2>/dev/null; then
  exec dmdsm run --sim water_bottle --record out/demo/bag --figure out/demo/water_bottle.png \
    --metrics out/demo/metrics.json
fi
echo "dmdsm demo: the live graph (simulated water bottle -> bag, figure, metrics) is not built yet."
echo "What exists now: the ROS 2 workspace, the interfaces and the transport check below."
python -m pytest -q -p no:cacheprovider test/test_transport.py
