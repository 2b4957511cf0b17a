#!/usr/bin/env bash
# Set up ihvs on a fresh Debian/Ubuntu machine: system libraries, a virtualenv in .venv, the CPU
# build of PyTorch, and ihvs with every extra (hardware drivers, tests). Safe to run again.
set -euo pipefail
cd "$(dirname "$0")"

# libegl1 + libgl1-mesa-dri: MuJoCo's offscreen rendering (EGL, Mesa llvmpipe on CPU machines);
# libusb-1.0-0: needed by pyrealsense2 even when no camera is attached.
packages="libegl1 libgl1-mesa-dri libusb-1.0-0"
if ! dpkg -s $packages >/dev/null 2>&1; then
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  $sudo apt-get update
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y --no-install-recommends $packages
fi

python3 -m venv .venv
.venv/bin/python -m pip install --upgrade pip
# The CPU build first: a bare 'torch' requirement would pull a CUDA build of several GB.
.venv/bin/pip install torch==2.13.0
.venv/bin/pip install -e '.[all]'
echo "ihvs is set up: .venv/bin/ihvs --help"
