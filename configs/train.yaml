# python -m smashg_torch.train gesture=ok            (one gesture)
# python -m smashg_torch.train gesture=all           (one model per gesture)
# python -m smashg_torch.train gesture=all pooled=true model=rff   (and one pooled model of every clip)
# python -m smashg_torch.train data.path=my_dataset model.params.gamma=0.02
# python -m smashg_torch.train +experiment=study        (configs/experiment/study.yaml)
defaults:
  - data: camera          # the built-in gestures as the camera sees them (shipped); data=builtin: the noise-free generator
  - model: eflow          # the default (stable by construction); model=krr is the study's reference
  - trainer: default
  - _self_

gesture: all            # a label of the dataset (exact, or e.g. thumbs-up / OK if unambiguous), or "all"
pooled: false           # with gesture=all, also fit one "all" model on the clips of every gesture
                        # (<checkpoint_dir>/all/<model>/). Exact kernels (model=krr, model=gp method=exact)
                        # grow with the square of ALL frames (memory) and their cube (time): for more than
                        # a few thousand frames use model=rff (linear in the frames) or model=gp
                        # (method=auto/variational: the sparse GP above max_exact pairs) for the pooled model
seed: 0
jobs: auto              # gestures fitted at once in worker processes (one torch thread each): auto (one per core, at most 4) or N; 1: in this process
ray: null               # fit the gestures as Ray tasks: local | auto | HOST:PORT (the extra: pip install -e ".[ray]"); null: no Ray
checkpoint_dir: checkpoints   # models go to <checkpoint_dir>/<gesture>/<model.name>/

standardizer:           # z = (x - mean) / scale, the space every model learns in
  per: shared           # shared: one for all gestures (their fields share one space) | label: one per gesture
  fit_on: frames        # frames: every valid frame | inputs: the frames that start a pair (the study's code)
  constant: fix         # fix: features constant in the data (3 of the palm frame's) are held still | sklearn: StandardScaler's tiny scale

features:               # the feature transform for hand clips (ignored for state datasets)
  rotation: euler       # euler (3 values) | 6d (6 values, no gimbal lock)
  include_root: false   # append the wrist position (3 values)

state:                  # what the dynamics learn about each frame
  order: 1              # 1: the features (positions) | 2: positions and velocities v[t] = x[t+1] - x[t],
                        # a second-order field (dx/dt = v, dv/dt learnt); rollouts still return positions
  velocity_target: auto # order 2: what the model's velocity half learns: next (the next velocity; rest where
                        # the model knows nothing) | rate (dv/dt) | auto (next for krr/rff/gp, rate for node/eflow)

hydra:
  run:
    dir: runs/train/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
  help:
    app_name: smashg_torch.train
    header: |
      python -m smashg_torch.train [KEY=VALUE ...]

      Learn a dynamics model y[t+1] = y[t] + f(y[t]) per gesture on standardised
      rotation-invariant hand features (or on generic state trajectories), and save it to
      <checkpoint_dir>/<gesture>/<model>/ (model.npz, model.json, config.yaml).
      With no data given, the shipped camera data is used (data=camera: the built-in gestures
      rendered and read back by the shipped pose network); data=builtin makes the noise-free
      generator's clips in data/builtin.
      gesture=all trains one model per label; pooled=true adds one "all" model fitted on
      every clip (exact krr / gp cost grows with the square of all frames: use model=rff or
      the sparse gp for it on large data).
    footer: |
      Examples:
        python -m smashg_torch.train gesture=ok
        python -m smashg_torch.train gesture=all model=krr model.params.gamma=0.02
        python -m smashg_torch.train gesture=all pooled=true model=rff
        python -m smashg_torch.train gesture=ok state.order=2      (positions and velocities)
        python -m smashg_torch.train +experiment=study
        python -m smashg_torch.train data.path=my_dataset data.generate=false data.holdout=0
