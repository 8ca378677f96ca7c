#!/usr/bin/env bash
# The embedded build of aerolite-infer (docs/EMBEDDED.md): inference only, no OpenCV (stb_image for
# images), statically linked, OpenMP; natively or cross-compiled for aarch64 (Jetson-class boards).
#
#   scripts/build-embedded.sh [native|aarch64|noomp]        (default: native)
#
# Installs the Debian 12 packages it needs when missing (like scripts/setup.sh: as root, or with
# sudo), configures with the CMake preset (embedded, embedded-aarch64, embedded-noomp), builds
# aerolite-infer and prints where the binary is and its size.
# Environment: BUILD_DIR (default: the preset's build-embedded-native / build-embedded-aarch64 /
#              build-embedded-noomp), JOBS (default: nproc), TARGETS (default: aerolite-infer),
#              NICE (e.g. 5: build with nice -n 5), AEROLITE_NO_INSTALL=1 (fail instead of installing).
set -euo pipefail
cd "$(dirname "$0")/.."

usage() { sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; }
kind=${1:-native}
case "$kind" in
  native) preset=embedded; default_dir=build-embedded-native; strip_tool=strip ;;
  noomp) preset=embedded-noomp; default_dir=build-embedded-noomp; strip_tool=strip ;;
  aarch64) preset=embedded-aarch64; default_dir=build-embedded-aarch64; strip_tool=aarch64-linux-gnu-strip ;;
  -h|--help) usage; exit 0 ;;
  *) usage >&2; exit 2 ;;
esac

# Header-only libraries and static archives only: nothing else is linked.
PKGS=(build-essential cmake libeigen3-dev nlohmann-json3-dev libstb-dev libcli11-dev)
if [[ "$kind" == aarch64 ]]; then
  PKGS+=(g++-aarch64-linux-gnu  # cross g++ with the aarch64 libc, libstdc++ and libgomp (static archives included)
         qemu-user)             # qemu-aarch64: runs the result here (tests, --help)
fi
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  if [[ "${AEROLITE_NO_INSTALL:-0}" == 1 ]]; then
    echo "build-embedded: missing packages: ${missing[*]} (apt-get install ${missing[*]})" >&2
    exit 1
  fi
  SUDO=""
  if [[ $(id -u) -ne 0 ]]; then SUDO="sudo"; fi
  echo "build-embedded: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

BUILD_DIR=${BUILD_DIR:-$default_dir}
JOBS=${JOBS:-$(nproc)}
TARGETS=${TARGETS:-aerolite-infer}
NICE_CMD=()
if [[ -n "${NICE:-}" ]]; then NICE_CMD=(nice -n "$NICE"); fi

t0=$SECONDS
cmake --preset "$preset" -B "$BUILD_DIR"
# shellcheck disable=SC2086
"${NICE_CMD[@]}" cmake --build "$BUILD_DIR" --target $TARGETS -j "$JOBS"
bin="$BUILD_DIR/infer/aerolite-infer"
[[ -x "$bin" ]] || { echo "build-embedded: $bin was not built" >&2; exit 1; }

size=$(stat -c %s "$bin")
stripped=$(mktemp)
"$strip_tool" -o "$stripped" "$bin" && ssize=$(stat -c %s "$stripped") || ssize=0
rm -f "$stripped"
echo "build-embedded: $preset built in $((SECONDS - t0)) s"
echo "build-embedded: binary $(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")"
echo "build-embedded: size $((size / 1024)) KiB ($((ssize / 1024)) KiB stripped: $strip_tool -o aerolite-infer.stripped $bin)"
if command -v file >/dev/null; then file -b "$bin" | sed 's/^/build-embedded: /'; fi
if [[ "$kind" == aarch64 ]]; then
  echo "build-embedded: try it here with: qemu-aarch64 $bin --help"
  echo "build-embedded: on the board: scp $bin user@jetson:~/ && ssh user@jetson ./aerolite-infer --help"
fi
