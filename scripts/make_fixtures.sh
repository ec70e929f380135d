#!/usr/bin/env bash
# Regenerate every fixture bag in bags/ from its shipped scene.
set -eo pipefail  # not -u: install/setup.bash reads unset variables
cd "$(dirname "$0")/.."
source scripts/env.sh
for name in aluminum_slot water_bottle coke_bottle multi_material_blocks wire_cutter \
            conditioner_bottle eraser; do
  rm -rf "bags/$name"
  dmdsm simulate "$name" -o "bags/$name"
done
