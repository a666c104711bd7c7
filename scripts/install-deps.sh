#!/usr/bin/env bash
# Installs the Debian packages Matryoshka builds against; quick and silent when all are present.
set -euo pipefail
packages=(cmake g++ make pkg-config libopenvdb-dev libboost-iostreams-dev libtbb-dev
          libhdf5-dev hdf5-tools libzstd-dev libpng-dev libgtest-dev
          nlohmann-json3-dev libcli11-dev zlib1g-dev)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
[ ${#missing[@]} -eq 0 ] && exit 0
echo "installing: ${missing[*]}" >&2
sudo=""; [ "$(id -u)" -ne 0 ] && sudo="sudo"
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
