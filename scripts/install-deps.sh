#!/usr/bin/env bash
# Installs the Debian packages Matryoshka builds and tests against; quick and silent when all are present.
set -euo pipefail
packages=(cmake g++ make pkg-config libopenvdb-dev libboost-iostreams-dev libtbb-dev
          libhdf5-dev hdf5-tools libzstd-dev libpng-dev libgtest-dev
          nlohmann-json3-dev libcli11-dev zlib1g-dev
          # viewer (JPEG frames, HTTP/WebSocket) and its browser tests
          libturbojpeg0-dev libwebsockets-dev chromium
          # Python module
          pybind11-dev python3-dev python3-numpy python3-pytest python3-pil
          # distributed rendering
          libopenmpi-dev openmpi-bin
          # fuzzing and sanitizer builds
          clang libfuzzer-14-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
# The browser tests drive chromium from Node (puppeteer-core); a machine may already carry a Node
# of its own with npm, which Debian's npm package would conflict with.
command -v npm >/dev/null 2>&1 || missing+=(nodejs npm)
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing: ${missing[*]}" >&2
sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
