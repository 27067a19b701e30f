# The scorer's small CPU configuration (`navscore train-scorer --config config/scorer/cpu.yaml --out ...`):
# every key of navscore_ros/core/scorer/train.py::TrainConfig. Dataset paths may name the planner as
# {planner}; build them first, e.g.
#   navscore dataset build --planner dd20 --scenes runs/small/scenes/train --design all --out runs/datasets/dd20_train
#   navscore dataset build --planner dd20 --scenes runs/small/scenes/val --design none --out runs/datasets/dd20_val
# Override any key with --set, e.g. --set planner=mf8 --set "sources=[lateral, longitudinal]".
scorer:
  planner: dd20
  train: runs/datasets/{planner}_train
  val: runs/datasets/{planner}_val
  sources: []                 # [] plain | [lateral, longitudinal] design | [random_lateral, random_longitudinal]
  extra_heads: [NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC]   # components the extra rows supervise
  model:                      # nine networks, width 32 with a per-network projection of the context
    width: 32
    heads: 4
    ffn: 64
    layers: 3
    dropout: 0.0
  epochs: 16
  batch_scenes: 32
  lr: 0.001
  min_lr_ratio: 0.05
  warmup_fraction: 0.05
  weight_decay: 0.0001
  grad_clip: 1.0
  seed: 0
  composition: epdms          # epdms (NC*DAC*DDC*TLC*(5EP+5TTC+2LK+2HC+2EC)/16) | epdms_no_ec (/14, EC head unused)
  threads: 2
  device: cpu                 # cpu | cuda | auto
