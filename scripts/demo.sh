#!/usr/bin/env bash
# `make demo` (after `make setup`): the learned scorer live on ROS 2, recorded, then evaluated offline.
#
#   1. `navscore run-pipeline`: scene_replay_node (first N scenes of the bag, paced by the selections) ->
#      planner_node (dd20) -> scorer_node (the shipped dd20 scorer) -> selection_recorder_node, one process
#      each on a private ROS domain; prints the counts (sent, pooled, selected, recorded, lost);
#   2. `navscore eval-bag`: from the recorded bag alone, the realised EPDMS of the planner's own pick, the
#      scorer's pick and best-of-N, per component; one figure of the scene where the scorer's pick gains most
#      over the planner's.
#
# Knobs (environment): DEMO_BAG (bags/procedural_test), DEMO_SCENES (48), DEMO_PLANNER (dd20),
# DEMO_SCORER ('' = shipped), DEMO_DOMAIN (ROS_DOMAIN_ID; default: a free one). Output: runs/demo/.
# The previous demo (live pool inspection with the labeler and rung services) is `make demo-inspect`.
set -euo pipefail
cd "$(dirname "$0")/.."

BAG=${DEMO_BAG:-bags/procedural_test}
N=${DEMO_SCENES:-48}
PLANNER=${DEMO_PLANNER:-dd20}
SCORER=${DEMO_SCORER:-}
OUT=runs/demo
NAVSCORE=.venv/bin/navscore
[ -x "$NAVSCORE" ] || { echo "demo: $NAVSCORE missing: run \`make setup\`" >&2; exit 2; }
rm -rf "$OUT"
t0=$(date +%s)

echo "== navscore run-pipeline --scenes $BAG --planner $PLANNER --out $OUT --max-scenes $N --paced"
"$NAVSCORE" run-pipeline --scenes "$BAG" --planner "$PLANNER" ${SCORER:+--scorer "$SCORER"} --out "$OUT" \
  --max-scenes "$N" --paced ${DEMO_DOMAIN:+--domain "$DEMO_DOMAIN"}

echo
echo "== navscore eval-bag $OUT   (offline EPDMS from the recorded bag alone)"
"$NAVSCORE" eval-bag "$OUT" --figure "$OUT/scorer_vs_planner.png" --csv "$OUT/scenes.csv"

echo
echo "demo: OK in $(( $(date +%s) - t0 )) s: recording $OUT/bag, logs $OUT/logs/, per-scene CSV $OUT/scenes.csv," \
     "figure $OUT/scorer_vs_planner.png"
