# Source this file (bash or zsh) for a shell with the project's venv, ROS 2 Jazzy, the workspace
# overlay, and every package's executables (install/*/lib/*) on PATH:
#     source scripts/env.sh
# It runs scripts/setup.sh first if the workspace has not been built yet.

# colcon's and ROS's setup scripts read unset variables; lift `set -u` while they run.
case $- in *u*) _amb_nounset=1; set +u ;; *) _amb_nounset= ;; esac

if [ -n "${BASH_SOURCE:-}" ]; then
  _amb_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
else
  _amb_root="$(cd "$(dirname "${(%):-%x}")/.." && pwd)"
fi

if [ ! -f "$_amb_root/install/setup.sh" ] || [ ! -x "$_amb_root/.venv/bin/python" ]; then
  bash "$_amb_root/scripts/setup.sh" || { echo "[env] set-up failed" >&2; [ -n "$_amb_nounset" ] && set -u; return 1; }
fi

if [ -f /opt/ros/jazzy/setup.sh ] && [ -z "${AMB_USE_WHEELS:-}" ]; then
  . /opt/ros/jazzy/setup.sh
else
  _amb_venv="$_amb_root/.venv"
  case ":${AMENT_PREFIX_PATH:-}:" in *":$_amb_venv:"*) ;; *)
    export AMENT_PREFIX_PATH="$_amb_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
  case ":${CMAKE_PREFIX_PATH:-}:" in *":$_amb_venv:"*) ;; *)
    export CMAKE_PREFIX_PATH="$_amb_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" ;; esac
  # The wheels re-execute every interpreter once to set LD_LIBRARY_PATH; setting it here saves
  # that second start in every node process.
  for _amb_lib in "$_amb_venv/lib" "$_amb_venv"/lib/python3.11/site-packages/ros_*.libs; do
    case ":${LD_LIBRARY_PATH:-}:" in *":$_amb_lib:"*) ;; *)
      export LD_LIBRARY_PATH="$_amb_lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" ;; esac
  done
  export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
  export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
  unset _amb_venv _amb_lib
fi

VIRTUAL_ENV_DISABLE_PROMPT="${VIRTUAL_ENV_DISABLE_PROMPT:-1}" . "$_amb_root/.venv/bin/activate"
. "$_amb_root/install/setup.sh"

for _amb_bin in "$_amb_root"/install/*/lib/*; do
  case "$_amb_bin" in */python3*) continue ;; esac
  [ -d "$_amb_bin" ] || continue
  case ":$PATH:" in *":$_amb_bin:"*) ;; *) export PATH="$_amb_bin:$PATH" ;; esac
done
# Discovery stays on this host unless widened on purpose (a rig's nodes must not meet a stranger's):
# export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET before sourcing to reach other machines.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# Fast DDS discovery and heartbeat timings for the graph (the file says why).
_amb_dds="$_amb_root/install/amb_driver/share/amb_driver/config/fastdds_graph.xml"
if [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ] && [ -f "$_amb_dds" ]; then
  export FASTRTPS_DEFAULT_PROFILES_FILE="$_amb_dds"
fi
export AMB_WORKSPACE="$_amb_root"
[ -n "$_amb_nounset" ] && set -u
unset _amb_root _amb_bin _amb_nounset _amb_dds
