#!/usr/bin/env bash
# Build and install the uav_harvest_msgs interface package into a virtual environment (its prefix),
# so that `import uav_harvest_msgs.msg` works with no ROS variables set.
# Usage: scripts/build_msgs.sh VENV_DIR [BUILD_DIR]
set -euo pipefail
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
venv=$(cd "$1" && pwd)
root=$(cd "$(dirname "$0")/.." && pwd)
build=${2:-$root/build/uav_harvest_msgs}
mkdir -p "$(dirname "$build")"
python=$venv/bin/python

# The exported CMake files of the ROS wheels name the wheel builder's interpreter
# (/opt/python/cp3XX-cp3XX/...): repoint them at this Python's include dir and numpy's.
pyinc=$("$python" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')
npinc=$("$python" -c 'import numpy; print(numpy.get_include())')
{ grep -rl /opt/python/ "$venv/share" --include='*.cmake' 2>/dev/null || true; } | xargs -r sed -i \
  -e "s#/opt/python/cp3[0-9]*-cp3[0-9]*/include/python3\.[0-9]*#$pyinc#g" \
  -e "s#/opt/python/cp3[0-9]*-cp3[0-9]*/lib/python3\.[0-9]*/site-packages/numpy/_core/include#$npinc#g"

export CMAKE_PREFIX_PATH=$venv AMENT_PREFIX_PATH=$venv PATH=$venv/bin:$PATH
cmake -S "$root/uav_harvest_msgs" -B "$build" -DCMAKE_INSTALL_PREFIX="$venv" -DBUILD_TESTING=OFF \
  -DPython3_EXECUTABLE="$python" -DCMAKE_BUILD_TYPE=Release -Wno-dev > "$build.configure.log" 2>&1 \
  || { tail -40 "$build.configure.log"; exit 1; }
cmake --build "$build" -j "$(nproc)" > "$build.build.log" 2>&1 || { tail -60 "$build.build.log"; exit 1; }
cmake --install "$build" > "$build.install.log" 2>&1 || { tail -40 "$build.install.log"; exit 1; }
echo "uav_harvest_msgs installed into $venv"
