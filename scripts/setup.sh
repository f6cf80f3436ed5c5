#!/usr/bin/env bash
# Creates .venv and installs everything Loopy needs, pinned. Re-running on a set-up machine is quick:
# apt and pip are skipped when their inputs have not changed since the last successful run.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

# open3d 0.20 links libusb-1.0 (ImportError: libusb-1.0.so.0 without it).
if ! ldconfig -p | grep -q 'libusb-1.0.so.0'; then
  if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

PY="${PYTHON:-python3.11}"
command -v "$PY" >/dev/null || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv

stamp=.venv/.loopy-installed
want="$(cat requirements.txt src/*/setup.py src/*/package.xml | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip
  .venv/bin/python -m pip install -q -r requirements.txt
  for pkg in src/*/; do
    .venv/bin/python -m pip install -q --no-deps --no-build-isolation --config-settings editable_mode=compat -e "$pkg"
  done
  .venv/bin/python -m pip check
  echo "$want" > "$stamp"
fi
# tf2_msgs (for /tf) has no wheel: build it with rosidl unless one is importable already.
bash scripts/build_tf2_msgs.sh "$root/.venv"
echo "loopy: environment ready in $root/.venv"
