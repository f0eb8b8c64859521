# Source me (after .setup/setup.sh): the workspace environment for running nodes and tests.
# - the venv is the ament prefix of the ROS 2 wheels; install/ is our colcon workspace;
# - LD_LIBRARY_PATH is set here once so the wheels' bootstrapper does not re-exec every Python
#   process (it checks _ROS_WHEELS_BOOTSTRAP_COMPLETE);
# - DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST); ROS_DOMAIN_ID is left to
#   the caller (the Makefile gives each run its own).
_dsdm_top=$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)
_dsdm_venv="$_dsdm_top/.venv"
export VIRTUAL_ENV="$_dsdm_venv"
export PATH="$_dsdm_venv/bin:$PATH"
export AMENT_PREFIX_PATH="$_dsdm_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_dsdm_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# colcon's scripts read unset variables: source them without `set -u` (restored after).
case $- in *u*) _dsdm_u=1; set +u ;; *) _dsdm_u= ;; esac
COLCON_CURRENT_PREFIX="$_dsdm_top/install" . "$_dsdm_top/install/local_setup.sh"
[ -n "$_dsdm_u" ] && set -u
_dsdm_ld="$_dsdm_venv/lib"
for _d in "$_dsdm_venv"/lib/python3.11/site-packages/ros_*.libs; do
  [ -d "$_d" ] && _dsdm_ld="$_dsdm_ld:$_d"
done
export LD_LIBRARY_PATH="$_dsdm_ld${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export RMW_IMPLEMENTATION=${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}
export PYTHONUNBUFFERED=1
export MPLBACKEND=Agg
unset _dsdm_top _dsdm_venv _dsdm_ld _d _dsdm_u
