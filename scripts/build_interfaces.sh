#!/usr/bin/env bash
# Generates and builds a ROS 2 interface package (msg/srv definitions, ament_cmake + rosidl) with the ROS
# wheels of the venv, and installs it under PREFIX (default: the venv). Used for tf2_msgs (no wheel carries
# it) and by the tests for a type the recorder does not know.
#   scripts/build_interfaces.sh PACKAGE_DIR [PREFIX] [VENV]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="$(cd "$1" && pwd)"
venv="${3:-$root/.venv}"
prefix="${2:-$venv}"
py="$venv/bin/python"

# Build-only wheels (cmake modules and generators), pinned to the Jazzy builds of requirements.txt.
"$py" -m pip install -q -r "$root/scripts/interface-build-requirements.txt"
# The wheels' exported CMake targets name the include paths of the machine that built them; point them at
# this interpreter's headers and numpy's (the generated C extension compiles against them).
py_inc="$("$py" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
[ -f "$py_inc/Python.h" ] || py_inc="/usr/include/python3.11"
np_inc="$("$py" -c 'import numpy; print(numpy.get_include())')"
find "$venv/share" -name '*__rosidl_generator_pyExport.cmake' -print0 | xargs -0 sed -i \
  -e "s#/opt/python/cp311-cp311/include/python3.11#$py_inc#g" \
  -e "s#/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include#$np_inc#g"

build="$(mktemp -d)"
trap 'rm -rf "$build"' EXIT
export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" PATH="$venv/bin:$PATH"
gen=(); command -v ninja >/dev/null && gen=(-G Ninja)
cmake "${gen[@]}" -S "$src" -B "$build" -DCMAKE_INSTALL_PREFIX="$prefix" -DPython3_EXECUTABLE="$py" \
  -DBUILD_TESTING=OFF -DCMAKE_BUILD_TYPE=Release >/dev/null
cmake --build "$build" -j "$(nproc)" >/dev/null
cmake --install "$build" >/dev/null
