# A tiny run of the experiment runner for CI (tests/core/scorer/test_scorer_train.py::test_experiment_smoke): one planner,
# four variants (two trained as the paper's, one deployed with exact components, one learning NC/TTC/TLC/EP only), two short logs, 20 test scenes, one epoch. Its numbers mean nothing; it checks that every step runs.
experiment:
  name: smoke
  planners: [mf8]
  variants: [plain, design, design+exact, plain-agents]
  seeds: [0]
  train_logs: 1
  val_logs: 1
  tests:
    procedural_test: bags/procedural_test
  max_test_scenes: 20
  workers: 1
  rungs:
    longitudinal:
      ramp_scale: speed
      ramp_time: 4.0
  train:
    model: {width: 16, heads: 2, ffn: 32, layers: 1}
    epochs: 1
    batch_scenes: 16
    threads: 1
