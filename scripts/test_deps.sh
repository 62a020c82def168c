#!/usr/bin/env bash
# What the tests need beyond cargo: the system HDF5 library (for the readers behind the `hdf5`
# feature), a Vulkan driver (Mesa's software device lavapipe, for the `gpu` feature's tests on
# wgpu) and the MuJoCo generators' Python venv (pinned in generators/requirements.txt).
# Installs whatever is missing; a no-op when all are there.
set -euo pipefail
cd "$(dirname "$0")/.."
packages=()
if ! pkg-config --exists hdf5 2>/dev/null && [ ! -e /usr/lib/x86_64-linux-gnu/hdf5/serial/libhdf5.so ] \
   && ! ls /usr/lib/*/libhdf5*.so >/dev/null 2>&1; then
  packages+=(libhdf5-dev pkg-config)
fi
if ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1 || ! ldconfig -p | grep -q libvulkan.so.1; then
  packages+=(mesa-vulkan-drivers libvulkan1)
fi
if [ "${#packages[@]}" -gt 0 ]; then
  sudo_=""
  [ "$(id -u)" -eq 0 ] || sudo_="sudo"
  echo "installing ${packages[*]} (apt)" >&2
  $sudo_ apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -q "${packages[@]}" >/dev/null
fi
bash generators/setup.sh >/dev/null
