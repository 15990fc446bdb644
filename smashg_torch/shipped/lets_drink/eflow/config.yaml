data:
  path: package:camera
  generate: false
  n_clips: 9
  seed: 0
  holdout: 0
model:
  name: eflow
  params:
    layers: 8
    hidden: 32
    scale: 1.0
    init_scale: 1.0
    window: 16
    velocity_weight: 0.0
    epochs: 60
    lr: 0.01
    weight_decay: 0.0
    batch_size: 64
    solver: rk4
    seed: 0
    subspace: 4
trainer:
  max_epochs: 200
  lr: 0.01
  weight_decay: 0.0
  patience: 20
  batch_size: 256
  accelerator: cpu
  precision: 64-true
  seed: 0
  log_dir: null
  progress: false
  val_clips: 1
gesture: all
pooled: false
seed: 0
checkpoint_dir: smashg_torch/shipped
standardizer:
  per: shared
  fit_on: frames
  constant: fix
features:
  rotation: euler
  include_root: false
state:
  order: 1
  velocity_target: auto
