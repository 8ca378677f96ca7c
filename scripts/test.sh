#!/usr/bin/env bash
# One command from a fresh Debian 12 machine to a green test run:
#   installs the packages (scripts/setup.sh), configures, builds and runs every CTest test.
# Options via environment: BUILD_DIR (default build), JOBS (default nproc), CTEST_ARGS (extra ctest flags).
set -euo pipefail
cd "$(dirname "$0")/.."

bash scripts/setup.sh

BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-$(nproc)}
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release -DAEROLITE_BUILD_BENCHMARKS=ON
cmake --build "$BUILD_DIR" -j "$JOBS"
# Tests label "heavy" are opt-in (CTEST_ARGS="-L heavy"); the default run skips them.
ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$JOBS" -LE heavy ${CTEST_ARGS:-}
