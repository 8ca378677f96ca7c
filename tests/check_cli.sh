#!/usr/bin/env bash
# The command line every tool shares (cli/include/aerolite/cli.h, CLI11):
#   check_cli.sh TOOL [SUBCOMMAND] OPTION [--options-file]
# TOOL --help and TOOL [SUBCOMMAND] --help exit 0, the latter listing OPTION; an unknown option exits 2 with a message
# naming it; --version prints "NAME X.Y.Z (commit ...)"; OPTION without its value exits 2 with
# "OPTION: missing value" (OPTION "-": the tool has no option with a value). --options-file: the tool reads
# its options from a TOML file (--options FILE; a subcommand's in its [section]): OPTION (a number) set to a
# word there is refused naming the word, an unknown name exits 2 naming it, so does a missing file.
set -uo pipefail
tool=$1 sub="" opt=$2 with_file=${3:-}
if [[ "$opt" != -* ]]; then sub=$2 opt=$3 with_file=${4:-}; fi
name=$(basename "$tool")
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fails=0
fail() { echo "FAIL: $name${sub:+ $sub}: $*"; fails=$((fails + 1)); }
# run ARGS...: the exit status in $rc, stdout in $work/out, stderr in $work/err
run() { "$tool" "$@" >"$work/out" 2>"$work/err"; rc=$?; }
cmd=()
[[ -n "$sub" ]] && cmd=("$sub")

run --help
[[ $rc == 0 ]] || fail "--help exited $rc"
run "${cmd[@]}" --help
[[ $rc == 0 ]] || fail "${cmd[*]} --help exited $rc"
if [[ "$opt" != "-" ]]; then grep -q -- "$opt" "$work/out" || fail "${cmd[*]} --help does not list $opt"; fi

run "${cmd[@]}" --no-such-option
[[ $rc == 2 ]] || fail "an unknown option exited $rc, expected 2"
grep -q -- "--no-such-option" "$work/err" || fail "the unknown option is not named: $(cat "$work/err")"

run --version
[[ $rc == 0 ]] || fail "--version exited $rc"
grep -Eq "^[^ ]+ [0-9]+\.[0-9]+\.[0-9]+ \(commit [^)]+\)$" "$work/out" || fail "--version printed '$(cat "$work/out")'"

if [[ "$opt" != "-" ]]; then
  run "${cmd[@]}" "$opt"
  [[ $rc == 2 ]] || fail "$opt without its value exited $rc, expected 2"
  grep -q -- "$opt: missing value" "$work/err" || fail "$opt without its value: $(cat "$work/err")"
fi

if [[ "$with_file" == --options-file ]]; then
  section=""
  [[ -n "$sub" ]] && section="[$sub]"
  printf '%s\n%s = "not-a-number-xyz"\n' "$section" "${opt#--}" >"$work/value.toml"
  run --options "$work/value.toml" "${cmd[@]}"
  [[ $rc == 2 ]] || fail "$opt = a word in the --options file exited $rc, expected 2"
  grep -q -- "$opt.*not-a-number-xyz" "$work/err" || fail "$opt from the --options file was not read: $(cat "$work/err")"
  printf '%s\nno-such-key = 1\n' "$section" >"$work/bad.toml"
  run --options "$work/bad.toml" "${cmd[@]}"
  [[ $rc == 2 ]] || fail "an unknown name in the --options file exited $rc, expected 2"
  grep -q "no-such-key" "$work/err" || fail "the unknown name in the --options file is not named: $(cat "$work/err")"
  run --options "$work/missing.toml" "${cmd[@]}"
  [[ $rc == 2 ]] || fail "a missing --options file exited $rc, expected 2"
  grep -q "missing.toml" "$work/err" || fail "the missing --options file is not named: $(cat "$work/err")"
fi

if ((fails)); then exit 1; fi
echo "ok: $name${sub:+ $sub}: --help, --version, unknown option, missing value${with_file:+, --options file}"
