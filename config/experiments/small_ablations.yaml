# The small experiment plus the paper's two ablations (lateral-only, longitudinal-only), one seed (2 CPU cores:
# ~12 min on top of `small`, whose datasets and scorers it reuses when run in a directory that links them):
#   mkdir -p runs/small_ablations && for d in scenes datasets scorers; do ln -sfn ../small/$d runs/small_ablations/$d; done
#   navscore experiment --config config/experiments/small_ablations.yaml --out runs/small_ablations
# Same keys and values as small.yaml except variants (small_extended.yaml adds a second seed).
experiment:
  name: small_ablations
  planners: [dd20, mf8]
  variants: [plain, random, design, lateral, longitudinal]
  seeds: [0]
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
