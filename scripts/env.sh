# Source me (bash):  source scripts/env.sh     (from any directory; scripts/setup first)
# Activates .venv, sources the colcon workspace and sets the DDS isolation default.
# Safe under `set -u` and `set -e`; restores the caller's `set -u`.

_hx_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
case $- in *u*) _hx_nounset=1 ;; *) _hx_nounset=0 ;; esac
_hx_rc=0
set +u  # venv activate and colcon's setup.bash read variables that may be unset

if [[ ! -x "$_hx_root/.venv/bin/python" || ! -f "$_hx_root/install/setup.bash" ]]; then
  echo "env.sh: run $_hx_root/scripts/setup first" >&2
  _hx_rc=1
else
  source "$_hx_root/.venv/bin/activate"
  # The venv prefix holds the ament index of the ROS wheels (std_msgs, rmw, ...).
  case ":${AMENT_PREFIX_PATH}:" in
    *":$VIRTUAL_ENV:"*) ;;
    *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
  esac
  source "$_hx_root/install/setup.bash"
  LD_LIBRARY_PATH="${LD_LIBRARY_PATH%:}"  # ament hook leaves a trailing ":" (= the cwd)
  # Python processes started from here must run the wheels' bootstrap (it sets
  # LD_LIBRARY_PATH for this venv); a flag inherited from another venv would skip it.
  unset _ROS_WHEELS_BOOTSTRAP_COMPLETE

  # DDS isolation: keep every socket on loopback (config/fastdds_localhost.xml),
  # unless the user chose a Fast DDS profile of their own.
  if [[ -z "${FASTRTPS_DEFAULT_PROFILES_FILE}" ]]; then
    export FASTRTPS_DEFAULT_PROFILES_FILE="$_hx_root/config/fastdds_localhost.xml"
    # Either variable makes rmw_fastrtps override the profile's transports and open
    # sockets on all interfaces again (docs/ros2-setup.md).
    unset ROS_AUTOMATIC_DISCOVERY_RANGE ROS_LOCALHOST_ONLY
  fi
fi

if [[ $_hx_nounset == 1 ]]; then set -u; fi
unset _hx_root _hx_nounset
if [[ $_hx_rc == 0 ]]; then unset _hx_rc; true; else unset _hx_rc; false; fi  # status of `source`
