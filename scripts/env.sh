# Source this file to use the workspace: venv, ROS 2 environment, loopback-only discovery.
#   source scripts/env.sh
# Every ROS process started from this shell (tests, demos, benchmarks) stays on 127.0.0.1.
_dmdsm_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export PYTHONUNBUFFERED=1
export VIRTUAL_ENV="$_dmdsm_root/.venv"
export PATH="$_dmdsm_root/.venv/bin:$PATH"
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_dmdsm_root/.venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_dmdsm_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export CMAKE_PREFIX_PATH="$_dmdsm_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
if [ -f "$_dmdsm_root/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  . "$_dmdsm_root/install/setup.bash"
fi
# The console scripts (dmdsm, the nodes) on PATH, as `ros2 run` would find them.
for _d in "$_dmdsm_root"/install/*/lib/dmdsm_*; do
  case ":$PATH:" in *":$_d:"*) ;; *) [ -d "$_d" ] && PATH="$_d:$PATH" ;; esac
done
export PATH
unset _dmdsm_root _d
