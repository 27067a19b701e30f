# The knobs that reproduce the shipped bags/procedural_test, generated before standstill starts existed:
# no log begins stopped in a queue, no stop-and-go or creeping leaders (every other knob keeps its default,
# so those logs are bit-identical to the ones in the bag). Regenerate the bag with
#   .venv/bin/python -m navscore_ros scenes generate --split test --logs 6 --seed 0 \
#       --config config/scenes_moving_starts.yaml --out bags/procedural_test --replace

starts:
  standstill_prob: 0.0
  stop_and_go_prob: 0.0
  creep_prob: 0.0
