#!/usr/bin/env bash
# The whole test suite: colcon test over every package, the graph-level tests in test/, ruff.
# Exits non-zero on any failure (colcon alone exits 0 on failing tests; pytest exits 5 when it
# collects nothing, which counts as a failure here too).
set -uo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
status=0

echo "=== ruff"
ruff check . || status=1

echo "=== colcon test"
rm -rf build/*/test_results
colcon test --return-code-on-test-failure --event-handlers console_direct+ \
  --pytest-args -q -p no:cacheprovider || status=1
colcon test-result --verbose || status=1

echo "=== test/ (graph level)"
python -m pytest -q -p no:cacheprovider test
rc=$?
[ $rc -eq 0 ] || status=1

exit $status
