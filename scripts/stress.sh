#!/usr/bin/env bash
# `make stress`: the live-pipeline and drop-counting tests, STRESS_COUNT times (default 10), each time in a
# fresh pytest session (the pipeline runs are module fixtures: `pytest --count` would re-check one run), with
# STRESS_BURNERS (default 4) CPU burner processes beside them, started here and always killed on exit
# (also on failure or Ctrl-C). Prints each run's result, each test's pass count and
# "stress: P of N runs passed"; exits 1 unless every run passed. Logs and JUnit XML: runs/stress/.
# Not part of `make test` / CI: it takes minutes per run on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
COUNT=${STRESS_COUNT:-10}
BURNERS=${STRESS_BURNERS:-4}
TESTS=${STRESS_TESTS:-"tests/ros/test_ros_scoring.py::test_pipeline_counts_are_exact
tests/ros/test_ros_scoring.py::test_two_pipelines_at_once_do_not_cross_talk
tests/ros/test_ros_pipeline.py::test_live_pipeline_summary_matches_the_core
tests/ros/test_ros_reliability.py::test_a_subscriber_queue_overflow_is_counted_and_warned
tests/ros/test_ros_reliability.py::test_scenes_sent_before_the_counter_matched_are_counted_and_warned
tests/ros/test_ros_reliability.py::test_readme_manual_pipeline_loses_nothing
tests/ros/test_ros_slow_machine.py"}
PY=.venv/bin/python
OUT=runs/stress
rm -rf "$OUT" && mkdir -p "$OUT"

burners=()
pytest_pid=
stop_burners() {
  for pid in "${burners[@]}"; do kill "$pid" 2>/dev/null || true; done
  for pid in "${burners[@]}"; do wait "$pid" 2>/dev/null || true; done
  burners=()
}
interrupted() {  # Ctrl-C or kill: stop the running pytest (it stops its nodes) and the burners
  stop_burners
  if [ -n "$pytest_pid" ]; then kill -INT "$pytest_pid" 2>/dev/null || true; wait "$pytest_pid" 2>/dev/null || true; fi
  exit 130
}
trap stop_burners EXIT
trap interrupted INT TERM
for _ in $(seq "$BURNERS"); do
  "$PY" -c 'while True: pass' &
  burners+=("$!")
done
echo "stress: $COUNT runs of $(echo "$TESTS" | wc -w) test selections with $BURNERS CPU burners (pids ${burners[*]}); logs in $OUT/"

passed=0
for i in $(seq "$COUNT"); do
  start=$(date +%s)
  # shellcheck disable=SC2086  # TESTS is a list of node ids
  "$PY" -m pytest $TESTS -q -p no:cacheprovider --junitxml="$OUT/run$i.xml" > "$OUT/run$i.log" 2>&1 &
  pytest_pid=$!
  rc=0
  wait "$pytest_pid" || rc=$?  # in the background, so a signal reaches the trap at once
  pytest_pid=
  if [ "$rc" -eq 0 ]; then
    passed=$((passed + 1))
    echo "stress: run $i of $COUNT passed ($(( $(date +%s) - start )) s): $(tail -n 1 "$OUT/run$i.log")"
  else
    echo "stress: run $i of $COUNT FAILED ($(( $(date +%s) - start )) s, $OUT/run$i.log): $(tail -n 1 "$OUT/run$i.log")"
  fi
done
stop_burners

"$PY" - "$OUT" <<'PYEOF'
import collections, pathlib, sys
import xml.etree.ElementTree as ET
runs = sorted(pathlib.Path(sys.argv[1]).glob("run*.xml"))
tally = collections.defaultdict(lambda: [0, 0])
for xml in runs:
    for case in ET.parse(xml).iter("testcase"):
        name = f"{case.get('classname')}::{case.get('name')}"
        bad = any(child.tag in ("failure", "error") for child in case)
        skipped = any(child.tag == "skipped" for child in case)
        tally[name][0] += 0 if bad or skipped else 1
        tally[name][1] += 1
for name, (ok, n) in sorted(tally.items()):
    print(f"stress: {ok:2d}/{n} {name}")
PYEOF
echo "stress: $passed of $COUNT runs passed with $BURNERS CPU burners"
[ "$passed" -eq "$COUNT" ]
