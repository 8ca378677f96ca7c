#!/usr/bin/env bash
# scripts/compare_decisions.py on two hand-made warn-eval outputs: the equal-frame count, the runs of differing
# frames, the --min-equal exit status and the refusals (other landings, other frame counts, not a warning.json).
#   check_compare_decisions.sh SOURCE_DIR
set -uo pipefail
src=$1
tool="$src/scripts/compare_decisions.py"
work=$(mktemp -d /tmp/aerolite-cmpdec.XXXXXX)
trap 'rm -rf "$work"' EXIT
fails=0
fail() { echo "FAIL: $*"; fails=$((fails + 1)); }
mk() {  # mk FILE '{"l0": "0011", ...}'
  printf '{"decisions": %s, "offline": {"overall": {"acc": 0.9, "fpr": 0.1}, "awd_s": 0.25}}\n' "$2" > "$1"
}
mk "$work/a.json" '{"l0": "0000011111", "l1": "00000000"}'
mk "$work/b.json" '{"l0": "0100011101", "l1": "00110000"}'   # l0: frames 1, 7 differ; l1: frames 2-3
out=$(python3 "$tool" "$work/a.json" "$work/b.json"); rc=$?
[[ $rc == 0 ]] || fail "exit $rc without --min-equal"
grep -q "^l0: 8/10 equal (80.00 %), differing runs of \[1, 1\]" <<<"$out" || fail "l0 line: $out"
grep -q "^l1: 6/8 equal (75.00 %), differing runs of \[2\]" <<<"$out" || fail "l1 line: $out"
grep -q "^all: 14/18 equal (77.78 %); 3 differing runs, 2 of one frame" <<<"$out" || fail "total line: $out"
grep -q "ACC 90.0 %, FPR 10.0 %, AWD 0.25 s" <<<"$out" || fail "the summary: $out"
python3 "$tool" "$work/a.json" "$work/b.json" --min-equal 77 > /dev/null; [[ $? == 0 ]] || fail "--min-equal 77 should pass"
python3 "$tool" "$work/a.json" "$work/b.json" --min-equal 78 > /dev/null 2>&1; [[ $? == 1 ]] || fail "--min-equal 78 should exit 1"
self=$(python3 "$tool" "$work/a.json" "$work/a.json" --min-equal 100) || fail "a run against itself: exit $?"
grep -q "^all: 18/18 equal (100.00 %); 0 differing runs" <<<"$self" || fail "a run against itself: $self"
python3 "$tool" "$work/a.json" "$work/b.json" --json | tail -n1 | python3 -c 'import json,sys; j=json.load(sys.stdin); assert j["equal"] == 14 and j["frames"] == 18, j' \
  || fail "--json figures"
# refusals, each naming what is wrong
mk "$work/c.json" '{"l0": "0000011111", "l2": "00000000"}'
err=$(python3 "$tool" "$work/a.json" "$work/c.json" 2>&1 >/dev/null); rc=$?
[[ $rc == 2 && $err == *"other landings"*"l1"* ]] || fail "other landings: rc $rc, $err"
mk "$work/d.json" '{"l0": "000001111", "l1": "00000000"}'
err=$(python3 "$tool" "$work/a.json" "$work/d.json" 2>&1 >/dev/null); rc=$?
[[ $rc == 2 && $err == *"l0 has 10 frames"*"9 in"* ]] || fail "other frame count: rc $rc, $err"
echo '{"x": 1}' > "$work/e.json"
err=$(python3 "$tool" "$work/a.json" "$work/e.json" 2>&1 >/dev/null); rc=$?
[[ $rc == 2 && $err == *"e.json has no 'decisions'"* ]] || fail "not a warning.json: rc $rc, $err"
err=$(python3 "$tool" "$work/a.json" "$work/missing.json" 2>&1 >/dev/null); rc=$?
[[ $rc == 2 && $err == *"cannot read"*"missing.json"* ]] || fail "missing file: rc $rc, $err"
((fails == 0)) && echo "compare_decisions: all checks passed"
exit $((fails > 0))
