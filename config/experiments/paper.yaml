# `navscore experiment --config config/experiments/paper.yaml --out runs/paper`: every row of the paper's
# Tables 2-5 (plain, random-matched, design, lateral-only, longitudinal-only; base planner and best-of-N come
# with every run), three seeds, 100 epochs, the paper's scorer width (= the planner's context width).
# For a bigger machine or a GPU (hours on 2 CPU cores).
experiment:
  name: paper
  planners: [dd20, mf8]
  variants: [plain, random, design, lateral, longitudinal]
  seeds: [0, 1, 2]
  train_logs: 60
  val_logs: 12
  procedural_seed: 0
  procedural_config: config/scenes.yaml
  tests:
    procedural_test: bags/procedural_test
    nuscenes: bags/nuscenes_mini
  workers: 8
  rungs:
    longitudinal:
      ramp_scale: speed
      ramp_time: 4.0
  train:
    model: {width: context, heads: 8, ffn: 1024, layers: 3, dropout: 0.1}
    epochs: 100
    batch_scenes: 64
    lr: 0.0005
    min_lr_ratio: 0.01
    warmup_fraction: 0.02
    threads: 0
    device: auto
