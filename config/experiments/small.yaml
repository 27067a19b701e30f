# `navscore experiment --config config/experiments/small.yaml --out runs/small [--export checkpoints/scorers]`
# Both planners, plain / random-matched / design (both) scorers, one seed, the CPU scorer config:
# sized for <= 30 min on 2 CPU cores. Keys: navscore_ros/core/scorer/experiment.py::ExperimentConfig.
experiment:
  name: small
  planners: [dd20, mf8]
  variants: [plain, random, design, plain+memory, design+memory, plain+exact, random+exact, design+exact,
             plain-agents, random-agents, design-agents]
  seeds: [0]
  train_logs: 30             # procedural train split (seed procedural_seed), generated into OUT/scenes/train
  val_logs: 8                # procedural val split: checkpoint selection (never the test logs)
  procedural_seed: 0
  procedural_config: config/scenes.yaml
  tests:                     # evaluated, never trained on
    procedural_test: bags/procedural_test
    nuscenes: bags/nuscenes_mini
  max_test_scenes: 0
  workers: 2
  train_workers: 2           # two scorers at a time, one thread each
  rungs:                     # overrides of config/rungs.yaml (docs/RUNGS.md: the tracker erases the fixed ramp)
    longitudinal:
      ramp_scale: speed
      ramp_time: 4.0
  train:                     # TrainConfig keys (config/scorer/cpu.yaml)
    model: {width: 32, heads: 4, ffn: 64, layers: 3, dropout: 0.0}
    epochs: 16
    batch_scenes: 32
    lr: 0.001
    threads: 1
    device: cpu
