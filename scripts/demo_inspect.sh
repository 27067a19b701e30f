#!/usr/bin/env bash
# `make demo-inspect` (after `make setup`): the inspection runtime on a sample bag, live, then one rendered scene.
#
#   1. `navscore bags info` on the bag;
#   2. a live pipeline on a private ROS_DOMAIN_ID (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), one process each:
#        scene_replay_node (first N scenes) -> /navscore/scene -> planner_node (dd20) -> /navscore/candidates
#        pool_inspector_node pairs scene + pool and calls labeler_node (/navscore/label_candidates) and
#        rung_generator_node (/navscore/generate_rungs); it prints one line per scene and the totals;
#   3. offline: the planner's pool for the bag's first scene drawn by `navscore render --planner`.
#
# Every process is reaped on exit, also on failure or Ctrl-C (SIGINT, wait, resend, SIGKILL); the live part
# is bounded by DEMO_TIMEOUT_S. Exit status non-zero when the inspector saw fewer than N scenes.
# Knobs (environment): DEMO_BAG (bags/procedural_test), DEMO_SCENES (8), DEMO_PLANNER (dd20),
# DEMO_DOMAIN (ROS_DOMAIN_ID, default from this shell's pid), DEMO_TIMEOUT_S (60). Logs: runs/demo_inspect/*.log.
set -euo pipefail
cd "$(dirname "$0")/.."

BAG=${DEMO_BAG:-bags/procedural_test}
N=${DEMO_SCENES:-8}
PLANNER=${DEMO_PLANNER:-dd20}
DOMAIN=${DEMO_DOMAIN:-$(( $$ % 101 + 1 ))}
TIMEOUT_S=${DEMO_TIMEOUT_S:-60}
RUN=runs/demo_inspect
EXE=install/navscore_ros/lib/navscore_ros
NAVSCORE=.venv/bin/navscore
[ -x "$EXE/pool_inspector_node" ] || { echo "demo: $EXE/pool_inspector_node missing: run \`make setup\`" >&2; exit 2; }
rm -rf "$RUN" && mkdir -p "$RUN"

echo "== navscore bags info $BAG"
"$NAVSCORE" bags info "$BAG"

set +u
# shellcheck disable=SC1091
source .venv/bin/activate && source install/setup.bash
set -u
export ROS_DOMAIN_ID=$DOMAIN ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST PYTHONUNBUFFERED=1 RCUTILS_COLORIZED_OUTPUT=0
unset ROS_LOCALHOST_ONLY

PIDS=()
NAMES=()
start() {  # start NAME ARGS...: an installed executable in the background, output to runs/demo_inspect/NAME.log
  local name=$1; shift
  "$EXE/$name" "$@" > "$RUN/$name.log" 2>&1 &
  PIDS+=($!); NAMES+=("$name")
}
reap() {  # SIGINT, wait <= 5 s, SIGINT again (a first one can be lost), wait, then SIGKILL
  local sig pid i
  for sig in INT INT KILL; do
    local alive=()
    for pid in "${PIDS[@]}"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
    [ ${#alive[@]} -eq 0 ] && break
    kill -s "$sig" "${alive[@]}" 2>/dev/null || true
    for i in $(seq 50); do
      local still=0
      for pid in "${alive[@]}"; do kill -0 "$pid" 2>/dev/null && still=1; done
      [ $still -eq 0 ] && break
      sleep 0.1
    done
  done
  for pid in "${PIDS[@]}"; do wait "$pid" 2>/dev/null || true; done
  PIDS=()
}
show_logs() {
  local name
  for name in "${NAMES[@]}" pool_inspector_node; do
    [ -f "$RUN/$name.log" ] && { echo "-- $RUN/$name.log (last 15 lines)"; tail -n 15 "$RUN/$name.log"; }
  done
}
trap reap EXIT
trap 'echo "demo: interrupted"; exit 130' INT TERM

echo "== live: scene_replay_node ($BAG, first $N scenes) -> planner_node ($PLANNER) -> pool_inspector_node"
echo "   + labeler_node + rung_generator_node   (ROS_DOMAIN_ID=$DOMAIN, discovery LOCALHOST, logs $RUN/)"
t0=$(date +%s)
start labeler_node
start rung_generator_node
start planner_node --ros-args -p profile:="$PLANNER"
# Waits for its two subscribers (planner_node, pool_inspector_node) and for the planner's pools to have
# their subscriber (the inspector) before the first scene.
start scene_replay_node --ros-args -p bag:="$BAG" -p max_scenes:="$N" -p rate_hz:=4.0 \
  -p wait_for_subscribers:=2 -p wait_for_candidates:=true -p wait_timeout_s:="$TIMEOUT_S" -p linger_s:=2.0
# The inspector in the foreground: its per-scene lines and totals on stdout, its ROS log to a file.
set +e
timeout -s INT -k 5 $(( ${TIMEOUT_S%.*} + 10 )) "$EXE/pool_inspector_node" --ros-args -p expect:="$N" \
  -p timeout_s:="$TIMEOUT_S" -p summary_json:="$RUN/summary.json" 2> "$RUN/pool_inspector_node.log"
rc=$?
set -e
reap
echo "   live pipeline: $(( $(date +%s) - t0 )) s, inspector exit status $rc"
seen=$(python -c "import json,sys; print(json.load(open(sys.argv[1]))['scenes'])" "$RUN/summary.json" 2>/dev/null || echo 0)
if [ "$rc" -ne 0 ] || [ "$seen" -lt "$N" ]; then
  echo "demo: FAILED: the inspector saw $seen of $N scenes (exit status $rc)" >&2
  show_logs >&2
  exit 1
fi

echo "== offline: the $PLANNER pool of the bag's first scene, drawn (the planner's own pick highlighted)"
echo "   navscore render $BAG --planner $PLANNER --out runs/demo_inspect_scene.png"
"$NAVSCORE" render "$BAG" --planner "$PLANNER" --out runs/demo_inspect_scene.png
echo "demo: OK: $seen scenes inspected live; summary $RUN/summary.json; picture runs/demo_inspect_scene.png"
