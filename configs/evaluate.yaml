# Cross-validated evaluation of one model on every gesture (see smashg_torch/evaluate.py):
# python -m smashg_torch.evaluate model=krr                 (leave-one-clip-out)
# python -m smashg_torch.evaluate model=gp folds=3 k=10     (3 folds, 10-step horizon)
# python -m smashg_torch.evaluate data.path=my_dataset data.generate=false out=runs/evaluate/mine
defaults:
  - data: camera
  - model: eflow
  - trainer: default
  - _self_
  - override hydra/job_logging: none     # nothing is written but the report in `out`

folds: null             # null: one fold per clip (leave-one-clip-out); N: clip j of a gesture -> fold j mod N
k: 5                    # horizon of the k-step error
recognition: auto       # one_step | likelihood | auto (likelihood when the model offers one)
out: runs/evaluate/${model.name}   # metrics.json, metrics.md, confusion.png, config.yaml
progress: true          # a progress bar over the folds on a terminal; one line per fold otherwise
ray: null               # run the folds as Ray tasks: local | auto | HOST:PORT (the extra: pip install -e ".[ray]"); null: no Ray
jobs: auto              # folds fitted at once in worker processes: auto (one per core, at most 4) or N; 1: in this process
validity: true          # hand data: validity of every scored rollout (palm, bones, IK joint limits, encode/decode) vs the held-out clips
rollouts: true          # write the scored rollouts (one per held-out clip, from its first frame) to <out>/rollouts/ (dataset format)
seed: 0

standardizer:           # z = (x - mean) / scale, the space every model learns in
  per: shared           # shared: one for all gestures (their fields share one space) | label: one per gesture
  fit_on: frames        # frames: every valid frame | inputs: the frames that start a pair (the study's code)
  constant: fix         # fix: features constant in the data (3 of the palm frame's) are held still | sklearn: StandardScaler's tiny scale

features:               # the feature transform for hand clips (ignored for state datasets)
  rotation: euler       # euler | 6d
  include_root: false

state:                  # what the dynamics learn about each frame
  order: 1              # 1: the features (positions) | 2: positions and velocities v[t] = x[t+1] - x[t],
                        # a second-order field (dx/dt = v, dv/dt learnt); rollouts still return positions
  velocity_target: auto # order 2: what the model's velocity half learns: next (the next velocity; rest where
                        # the model knows nothing) | rate (dv/dt) | auto (next for krr/rff/gp, rate for node/eflow)

trainer:
  progress: false       # no Lightning bar per fitted model (the folds have their own)

hydra:
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
