#!/usr/bin/env bash
# Installs the Debian 12 packages AeroLite needs to build and test. A no-op when all are present.
# Run as root (or with sudo available). Set AEROLITE_WITH_TORCH=1 to also install the PyTorch
# reference tools (only needed to regenerate fixtures or run the PyTorch benchmark comparison).
#   scripts/setup.sh          everything: the tools and the whole test suite (scripts/test.sh)
#   scripts/setup.sh --main   only what the main job builds with (scripts/main-job.sh): a fresh
#                             machine skips the test-only packages (cross compiler, qemu, GStreamer, MPI)
# The full set also tries clang and its libFuzzer runtime for the fuzz test (scripts/fuzz.sh); if they cannot be
# installed, setup still succeeds and that test reports itself skipped.
set -euo pipefail

PKGS=(
  build-essential cmake pkg-config
  libeigen3-dev          # GEMM kernels
  libomp-dev             # OpenMP runtime headers (GCC's libgomp ships with g++)
  nlohmann-json3-dev     # safetensors headers, configs
  libcli11-dev           # the command line of every tool (CLI11, header only)
  libstb-dev             # image I/O for the lean inference build
  libopencv-dev          # video / camera I/O and drawing
  python3                # small test and report scripts (standard library only)
  libcurl4-openssl-dev   # webhook alerts
  libmosquitto-dev       # MQTT alerts
  libcpp-httplib-dev     # the operator console (aerolite-infer --serve; optional in CMake)
  libonnx-dev libprotobuf-dev   # the ONNX export (aerolite-export; optional in CMake)
)
case "${1:-}" in
  --main) ;;
  "")
    PKGS+=(
      catch2                 # unit tests (Catch2 v2)
      libopenmpi-dev openmpi-bin    # data-parallel training under mpirun and its tests (AEROLITE_MPI; optional in CMake)
      mosquitto mosquitto-clients   # broker and mosquitto_sub for the alerts integration test
      python3-gi gir1.2-gstreamer-1.0 gir1.2-gst-rtsp-server-1.0 gstreamer1.0-plugins-base gstreamer1.0-plugins-good
                             # the local RTSP server of the stream test (tests/stream/rtsp_server.py)
      chromium               # headless browser of the console test (tests/console; Skipped without it)
      g++-aarch64-linux-gnu  # embedded build: aarch64 cross compiler (tests/embedded)
      qemu-user              # qemu-aarch64 runs the aarch64 binary (tests/embedded)
    )
    # node + npm: the ONNX parity test runs the exported file in onnxruntime-node (tests/check_onnx_export.sh); the
    # console test drives chromium from node (tests/console/console_browser.js, no npm package).
    # Skipped where a node with npm is already installed (e.g. NodeSource's nodejs, which bundles npm).
    if ! command -v node > /dev/null || ! command -v npm > /dev/null; then PKGS+=(nodejs npm); fi
    ;;
  *) echo "usage: scripts/setup.sh [--main]" >&2; exit 2 ;;
esac
if [[ "${AEROLITE_WITH_TORCH:-0}" == "1" ]]; then
  # OpenBLAS: Debian's PyTorch otherwise runs its BLAS calls (torchvision's deformable conv, linear
  # layers) on the netlib reference BLAS, 5-12x slower: not the PyTorch a user would compare with.
  PKGS+=(python3-torch python3-torchvision python3-numpy libopenblas0-openmp)
fi

OPTIONAL=()  # tried after the required packages; a failure is reported, not fatal
[[ -z "${1:-}" ]] && OPTIONAL=(clang libclang-rt-14-dev)  # scripts/fuzz.sh: clang++ -fsanitize=fuzzer

is_installed() { dpkg-query -W -f='${Status}' "$1" 2>/dev/null | grep -q "install ok installed"; }
SUDO=""
if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
install_optional() {
  local want=()
  for p in "${OPTIONAL[@]}"; do is_installed "$p" || want+=("$p"); done
  ((${#want[@]} == 0)) && return 0
  echo "setup: installing (optional) ${want[*]}"
  if ! { $SUDO apt-get update -qq && $SUDO apt-get install -y -qq --no-install-recommends "${want[@]}"; }; then
    echo "setup: could not install ${want[*]}: the fuzz test (scripts/fuzz.sh) will be skipped" >&2
  fi
}

missing=()
for p in "${PKGS[@]}"; do
  is_installed "$p" || missing+=("$p")
done
if ((${#missing[@]} == 0)); then
  echo "setup: all ${#PKGS[@]} packages present"
  install_optional
  exit 0
fi

echo "setup: installing ${missing[*]}"
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
install_optional
echo "setup: done"
