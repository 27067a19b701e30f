# The small experiment with every row of the paper's ablations and a second seed (2 CPU cores: ~40 min
# on top of `small`, whose datasets and seed-0 scorers it reuses when run in a directory that links them):
#   mkdir -p runs/small_extended && for d in scenes datasets scorers; do ln -sfn ../small/$d runs/small_extended/$d; done
#   navscore experiment --config config/experiments/small_extended.yaml --out runs/small_extended
# Same keys and values as small.yaml except variants and seeds.
experiment:
  name: small_extended
  planners: [dd20, mf8]
  variants: [plain, random, design, lateral, longitudinal]
  seeds: [0, 1]
  train_logs: 30
  val_logs: 8
  procedural_seed: 0
  procedural_config: config/scenes.yaml
  tests:
    procedural_test: bags/procedural_test
    nuscenes: bags/nuscenes_mini
  max_test_scenes: 0
  workers: 2
  train_workers: 2           # two scorers at a time, one thread each
  rungs:
    longitudinal:
      ramp_scale: speed
      ramp_time: 4.0
  train:
    model: {width: 32, heads: 4, ffn: 64, layers: 3, dropout: 0.0}
    epochs: 16
    batch_scenes: 32
    lr: 0.001
    threads: 1
    device: cpu
