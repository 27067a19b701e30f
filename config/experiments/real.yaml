# `navscore experiment --config config/experiments/real.yaml --out runs/real [--export checkpoints/scorers]`
# The paper's question on real logs (issue 21): both planners; plain, random-matched and design scorers
# (and the same scorers deployed with the exact t0 components + EC, the default of docs/SCORER.md); 3 seeds;
# the nuScenes logs in 5 folds by log (folds.py: each fold trains on the procedural train logs plus the real
# logs outside it, selects its epoch on the procedural val logs plus one real log held out of training, and
# scores the fold's own logs), tested on procedural_test and on the pooled out-of-fold nuScenes windows,
# with 90 % bootstrap-over-logs intervals. 90 scorers (2 planners x 3 x 3 seeds x 5 folds) + the 2 shipped
# ones (the default, trained on every real log): sized for <= 2 h on 2 CPU cores (docs/SCORER.md, "Real logs", says
# what it cost). Resumable: a rerun reuses every finished dataset shard and scorer.
# The same keys as small.yaml; with your own ScenarioNet logs, convert them to a scene bag and name it in folds.bags.
experiment:
  name: real
  planners: [dd20, mf8]
  variants: [plain, random, design, plain+exact, random+exact, design+exact]
  seeds: [0, 1, 2]
  train_logs: 30
  val_logs: 8
  procedural_seed: 0
  procedural_config: config/scenes.yaml
  tests:
    procedural_test: bags/procedural_test
  folds:
    bags: [bags/nuscenes_mini]
    k: 5
    name: nuscenes
  max_test_scenes: 0
  workers: 2
  train_workers: 2           # two scorers at a time, one thread each (1.4x the throughput of one on two threads)
  rungs:
    longitudinal:
      ramp_scale: speed
      ramp_time: 4.0
  train:
    model: {width: 32, heads: 4, ffn: 64, layers: 3, dropout: 0.0}
    epochs: 8
    batch_scenes: 32
    lr: 0.001
    threads: 1
    device: cpu
