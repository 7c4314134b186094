#!/usr/bin/env bash
# Create .venv at the repository root and install estac with everything CI tests.
# Run as root on a fresh Debian machine it also installs the system libraries that
# open3d (libusb) and MuJoCo's headless EGL rendering need.
set -euo pipefail
cd "$(dirname "$0")/.."

system_packages=(libusb-1.0-0 libegl1 libegl-mesa0 libgl1 libglib2.0-0 libgomp1)
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    missing=()
    for pkg in "${system_packages[@]}"; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
    done
    if [ ${#missing[@]} -gt 0 ]; then
        echo "setup: installing ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    fi
fi

[ -x .venv/bin/python ] || python3.11 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# torch first and pinned: the CPU build; an unpinned torch would pull a multi-GB CUDA build.
.venv/bin/python -m pip install -q -c scripts/constraints.txt "torch==2.13.0"
# the versions the results were measured with (scripts/constraints.txt)
.venv/bin/python -m pip install -q -c scripts/constraints.txt -e ".[learned,dev,ray,realsense]"
echo "setup: .venv ready"
