#!/usr/bin/env bash
# Builds tf2_msgs (no wheel carries it) from the Jazzy definitions in scripts/tf2_msgs into the venv, so that
# nodes can publish /tf and /tf_static with the real type (same type hash as upstream). Skipped when
# tf2_msgs already imports (a system ROS install wins).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${1:-$root/.venv}"
if "$venv/bin/python" -c "import tf2_msgs.msg" 2>/dev/null; then exit 0; fi
bash "$root/scripts/build_interfaces.sh" "$root/scripts/tf2_msgs" "$venv" "$venv"
"$venv/bin/python" -c "import tf2_msgs.msg" && echo "loopy: built tf2_msgs into $venv"
