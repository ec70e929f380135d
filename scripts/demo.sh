#!/usr/bin/env bash
# `make demo`: the main job on its embedded default. The simulated sensor scans the
# half-filled water bottle through the live graph (virtual device on a pty -> driver_node ->
# tof_node -> fusion_node -> msm_node, each its own process, loopback-only DDS), everything is
# recorded, and the recording is scored: bag, figure and metrics in out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
out=out/demo
rm -rf "$out"   # the demo's own output directory: a re-run replaces it
mkdir -p "$out"
dmdsm run --sim water_bottle --record "$out/bag" --figure "$out/water_bottle.png" \
  --metrics "$out/metrics.json"
echo
echo "bag:     $out/bag"
echo "figure:  $out/water_bottle.png"
echo "metrics: $out/metrics.json"
python - "$out/metrics.json" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
e = m.get('contour_error_mm', {})
for k in ('oa', 'us', 'fused'):
    if e.get(k, {}).get('n'):
        print(f"  contour error {k:5s}: {e[k]['mean']:.3f} +- {e[k]['std']:.3f} mm (n={e[k]['n']})")
for k, v in m.get('tpr', {}).items():
    print(f"  TPR {k:8s}: {100 * v:.1f} %")
if 'msm' in m:
    print('  MSM:', m['msm'])
PY
