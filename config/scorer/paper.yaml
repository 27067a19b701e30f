# The paper's scorer configuration (§3.2, §5.1): width = the planner's context width (256 dd20, 128 mf8),
# 100 epochs. For a bigger machine or a GPU (device: auto). Same keys as config/scorer/cpu.yaml.
scorer:
  planner: dd20
  train: runs/datasets/{planner}_train
  val: runs/datasets/{planner}_val
  sources: [lateral, longitudinal]
  extra_heads: [NC, DAC, DDC, TLC, EP, TTC, LK, HC, EC]
  model:
    width: context            # replaced by the planner's context width
    heads: 8
    ffn: 1024
    layers: 3
    dropout: 0.1
  epochs: 100
  batch_scenes: 64
  lr: 0.0005
  min_lr_ratio: 0.01
  warmup_fraction: 0.02
  weight_decay: 0.0001
  grad_clip: 1.0
  seed: 0
  composition: epdms
  threads: 0                  # 0 = torch's default
  device: auto
