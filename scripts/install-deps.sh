#!/usr/bin/env bash
# Installs the Debian bookworm packages loopid needs to build, test and run,
# skipping those already present. Run as root (or with sudo available).
#   scripts/install-deps.sh             the build and run dependencies
#   scripts/install-deps.sh PKG...      these packages instead (install-test-deps.sh)
set -euo pipefail
packages=(
  build-essential cmake ninja-build pkg-config
  libeigen3-dev nlohmann-json3-dev libcpp-httplib-dev libspdlog-dev catch2
  libsqlite3-dev libpq-dev libssl-dev zlib1g-dev libbrotli-dev
  python3 python3-numpy curl
)
[ "$#" -gt 0 ] && packages=("$@")
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "installing: ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "all packages present: ${packages[*]}"
fi
