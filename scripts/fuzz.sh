#!/usr/bin/env bash
# Builds the libFuzzer harnesses of the file parsers (tests/fuzz, clang with ASan + UBSan) in their own build folder
# and runs each in turn: first the regression inputs (tests/fuzz/regressions/NAME), then fuzzing from the seed corpus
# (tests/fuzz/corpus/NAME) with its dictionary (tests/fuzz/dict/NAME.dict). docs/TESTING.md, "Fuzzing".
#   scripts/fuzz.sh [--seconds N] [--runs N] [--only NAME[,NAME...]] [--no-build]
#     --seconds N   fuzz each harness for N seconds (default 60)
#     --runs N      fuzz each harness for N executions instead (libFuzzer -runs: the replay of the corpus counts;
#                   the documented long run: --runs 1000000)
#     --only NAMES  only these harnesses (safetensors, coco, model_config, train_config, landing_truth, alert_journal,
#                   console_request)
# Prints per harness the executions, executions per second and the corpus size. Exit 0: nothing found; 1: a harness
# found something (crash, sanitizer report, uncaught exception, timeout, out of memory), its input kept under
# BUILD_DIR/fuzz-findings/NAME/; 77: clang or its libFuzzer runtime is missing (scripts/setup.sh installs them);
# 2: bad usage or a failed build.
# Environment: BUILD_DIR (default build-fuzz), JOBS (build jobs, default nproc), NICE (e.g. 19: run at that niceness).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

ALL=(safetensors coco model_config train_config landing_truth alert_journal console_request)
SECONDS_EACH=60
RUNS=""
ONLY=""
BUILD=1
while (($#)); do
  case "$1" in
    --seconds) SECONDS_EACH=${2:?--seconds needs N}; shift 2 ;;
    --runs) RUNS=${2:?--runs needs N}; shift 2 ;;
    --only) ONLY=${2:?--only needs NAME}; shift 2 ;;
    --no-build) BUILD=0; shift ;;
    -h|--help) sed -n '2,/^set /{/^#/p}' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "fuzz.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[[ "$SECONDS_EACH" =~ ^[0-9]+$ && "$SECONDS_EACH" -gt 0 ]] || { echo "fuzz.sh: --seconds must be a positive integer" >&2; exit 2; }
[[ -z "$RUNS" || "$RUNS" =~ ^[0-9]+$ ]] || { echo "fuzz.sh: --runs must be a positive integer" >&2; exit 2; }
NAMES=("${ALL[@]}")
if [[ -n "$ONLY" ]]; then
  IFS=, read -r -a NAMES <<<"$ONLY"
  for n in "${NAMES[@]}"; do
    [[ " ${ALL[*]} " == *" $n "* ]] || { echo "fuzz.sh: no harness '$n' (have: ${ALL[*]})" >&2; exit 2; }
  done
fi

BUILD_DIR=${BUILD_DIR:-build-fuzz}
JOBS=${JOBS:-$(nproc)}
RUN=()
[[ -n "${NICE:-}" ]] && RUN=(nice -n "$NICE")

# clang and libFuzzer: a trivial fuzzer must compile and link.
CXX=${FUZZ_CXX:-clang++}
probe=$(mktemp -d)
trap 'rm -rf "$probe"' EXIT
echo 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long) { return 0; }' >"$probe/p.cpp"
if ! command -v "$CXX" >/dev/null || ! "$CXX" -fsanitize=fuzzer,address,undefined "$probe/p.cpp" -o "$probe/p" 2>"$probe/err"; then
  echo "fuzz.sh: SKIPPED: $CXX with libFuzzer (-fsanitize=fuzzer) is not available; scripts/setup.sh installs clang and libclang-rt-14-dev" >&2
  [[ -s "$probe/err" ]] && sed 's/^/  /' "$probe/err" | head -5 >&2
  exit 77
fi

if ((BUILD)); then
  launcher=()
  command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
  mkdir -p "$BUILD_DIR"
  "${RUN[@]}" cmake -S . -B "$BUILD_DIR" -DCMAKE_CXX_COMPILER="$CXX" -DCMAKE_BUILD_TYPE=RelWithDebInfo \
    -DAEROLITE_FUZZ=ON -DAEROLITE_BUILD_TESTS=OFF -DAEROLITE_BUILD_BENCHMARKS=OFF -DAEROLITE_OPENMP=OFF \
    "${launcher[@]}" >"$BUILD_DIR/configure.log" 2>&1 || { cat "$BUILD_DIR/configure.log" >&2; exit 2; }
  targets=()
  for n in "${NAMES[@]}"; do targets+=("fuzz_$n"); done
  "${RUN[@]}" cmake --build "$BUILD_DIR" -j "$JOBS" --target "${targets[@]}" || exit 2
fi

status=0
summary=()
for n in "${NAMES[@]}"; do
  bin="$BUILD_DIR/tests/fuzz/fuzz_$n"
  [[ -x "$bin" ]] || { echo "fuzz.sh: $bin is not built" >&2; exit 2; }
  work="$BUILD_DIR/fuzz-run/$n"             # the corpus grown by this and earlier runs
  findings="$BUILD_DIR/fuzz-findings/$n/"   # crash-*, timeout-*, oom-* inputs
  mkdir -p "$work" "$findings"
  log="$BUILD_DIR/fuzz-run/$n.log"
  opts=(-error_exitcode=1 -timeout_exitcode=1 -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=1024 -max_len=65536 -print_final_stats=1
        -artifact_prefix="$findings")
  [[ -f tests/fuzz/dict/$n.dict ]] && opts+=(-dict="tests/fuzz/dict/$n.dict")

  # 1. The inputs that once crashed (each is run once; all must pass).
  reg=(tests/fuzz/regressions/$n/*)
  if [[ -e "${reg[0]}" ]]; then
    if ! "${RUN[@]}" "$bin" "${opts[@]}" "${reg[@]}" >"$log.regressions" 2>&1; then
      echo "fuzz.sh: $n: a regression input fails again (log $log.regressions):" >&2
      tail -30 "$log.regressions" >&2
      status=1
      summary+=("$n: REGRESSION FAILED")
      continue
    fi
  fi

  # 2. Fuzzing.
  if [[ -n "$RUNS" ]]; then budget=(-runs="$RUNS"); else budget=(-max_total_time="$SECONDS_EACH"); fi
  start=$(date +%s)
  set +e
  "${RUN[@]}" "$bin" "${opts[@]}" "${budget[@]}" "$work" "tests/fuzz/corpus/$n" >"$log" 2>&1
  rc=$?
  set -e
  took=$(( $(date +%s) - start ))
  execs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  eps=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  units=$(find "$work" -type f | wc -l)
  line=$(printf '%-14s %10s executions in %4d s, %7s exec/s, corpus %d' "$n" "${execs:-?}" "$took" "${eps:-?}" "$units")
  if ((rc != 0)); then
    status=1
    found=$(ls -t "$findings" 2>/dev/null | head -1)
    line+="  FOUND SOMETHING (exit $rc): ${found:+$findings$found}, log $log"
    echo "fuzz.sh: $n found something; the end of its log:" >&2
    grep -v '^#[0-9]' "$log" | tail -40 >&2
  fi
  echo "$line"
  summary+=("$line")
done

if [[ -n "$RUNS" ]]; then per="$RUNS runs"; else per="$SECONDS_EACH s"; fi
echo "fuzz.sh: summary ($per per harness)"
printf '  %s\n' "${summary[@]}"
exit $status
