#!/usr/bin/env bash
# ROS 1 for `fastvg ros` and its tests (tests/test_ros_node.py): Debian's own ROS 1 packages
# (ros_comm 1.15, no /opt/ros, nothing to source), made importable from the project's venv.
#
# 1. apt: ros-core (roscore, rosmaster) and the Python message packages. Skipped when they are
#    already installed; needs root (or sudo) otherwise. No cv_bridge: fastvg decodes images itself.
# 2. venv: a curated folder of symlinks to Debian's ROS modules, named by a .pth file in the
#    venv's site-packages. The .pth entry comes after site-packages, so anything the venv has
#    (numpy, torch, PyYAML) stays the venv's; Debian only fills in what ROS needs and pip lists
#    nothing new. Running this again changes nothing.
#
# Environment: VENV (default ./.venv), FASTVG_ROS_SKIP_APT=1 to only link the venv.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${VENV:-.venv}
DIST=/usr/lib/python3/dist-packages
PACKAGES=(ros-core python3-rospy python3-sensor-msgs python3-std-msgs python3-std-srvs)

missing=()
for pkg in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ "${#missing[@]}" -gt 0 ] && [ "${FASTVG_ROS_SKIP_APT:-0}" != "1" ]; then
  if ! command -v apt-get >/dev/null; then
    echo "ros.sh: no apt-get here; install ROS 1 (rospy, sensor_msgs, std_msgs, std_srvs) yourself" >&2
    exit 1
  fi
  SUDO=()
  if [ "$(id -u)" != "0" ]; then
    if command -v sudo >/dev/null; then SUDO=(sudo); else
      echo "ros.sh: run as root to install: apt-get install ${missing[*]}" >&2; exit 1
    fi
  fi
  echo "ros.sh: installing ${missing[*]}" >&2
  "${SUDO[@]}" apt-get -o DPkg::Lock::Timeout=600 update -qq
  DEBIAN_FRONTEND=noninteractive "${SUDO[@]}" apt-get -o DPkg::Lock::Timeout=600 install -y -qq \
    --no-install-recommends "${PACKAGES[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  echo "ros.sh: no venv at $VENV (run scripts/install.sh first); ROS is installed but not linked" >&2
  exit 1
fi
SITE=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
EXT=$("$VENV/bin/python" -c 'import sysconfig; print(sysconfig.get_config_var("EXT_SUFFIX"))')
LINKS="$(cd "$VENV" && pwd)/ros_py"
rm -rf "$LINKS" && mkdir -p "$LINKS"   # the folder is ours: rebuilt from scratch each run
# ROS's own modules, then the libraries they import (PyYAML, rospkg, catkin_pkg, pyparsing: used only where
# the venv lacks them; not on the venv's pip list).
MODULES=(rospy rosgraph roslib genpy genmsg catkin roscpp rosgraph_msgs std_msgs sensor_msgs
         geometry_msgs std_srvs rospkg catkin_pkg yaml pyparsing)
for m in "${MODULES[@]}"; do
  if [ -e "$DIST/$m" ]; then ln -sfn "$DIST/$m" "$LINKS/$m"; fi
done
if [ -e "$DIST/netifaces$EXT" ]; then ln -sfn "$DIST/netifaces$EXT" "$LINKS/netifaces$EXT"; fi
echo "$LINKS" > "$SITE/fastvg_ros_debian.pth"
if ! "$VENV/bin/python" -c 'import rospy, sensor_msgs.msg, std_msgs.msg, std_srvs.srv' 2>/dev/null; then
  echo "ros.sh: rospy is still not importable from $VENV/bin/python" >&2
  "$VENV/bin/python" -c 'import rospy, sensor_msgs.msg, std_msgs.msg, std_srvs.srv' || true
  exit 1
fi
echo "ros.sh: rospy importable from $VENV/bin/python (links in $LINKS)" >&2
