#!/usr/bin/env bash
# Set up lastcot on a fresh Debian 12 machine and run it.
#   tools/setup.sh           install what is missing, build, convert the shipped Bridge sample
#   tools/setup.sh --test    the same, then run every test (ctest)
# Run as root (or with sudo) when packages are missing. Nothing is downloaded but Debian packages.
set -euo pipefail
cd "$(dirname "$0")/.."

PACKAGES=(
  cmake g++ make pkg-config
  libprotobuf-dev protobuf-compiler libarchive-dev libspdlog-dev libfmt-dev libcli11-dev
  libyaml-cpp-dev nlohmann-json3-dev libssl-dev libtbb-dev libopencv-dev
  libgtest-dev libgmock-dev libbenchmark-dev libtinyxml2-dev
  libpcl-dev liboctomap-dev libassimp-dev librosbag-dev libsensor-msgs-dev
  python3 python3-numpy python3-open3d
)
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

BUILD_DIR=${BUILD_DIR:-build}
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release
cmake --build "$BUILD_DIR" -j "$(nproc)"

# The main job: the Bridge sample shipped in tests/data, converted into workspace/.
"$BUILD_DIR"/tools/lastcot-run configs/bridge.yaml --workspace workspace/bridge
echo "setup: dataset written to workspace/bridge/assemble (see its manifest.json)"

if [ "${1:-}" = "--test" ]; then
  ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$(nproc)"
fi
