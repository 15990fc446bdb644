# python -m smashg_torch.train gesture=ok            (one gesture)
# python -m smashg_torch.train gesture=all           (each gesture + one model for all)
# python -m smashg_torch.train data.path=my_dataset model.params.gamma=0.02
# python -m smashg_torch.train +experiment=study        (configs/experiment/study.yaml)
defaults:
  - data: builtin
  - model: krr
  - trainer: default
  - _self_

gesture: all            # a label of the dataset, or "all"
seed: 0
checkpoint_dir: checkpoints   # models go to <checkpoint_dir>/<gesture>/<model.name>/

features:               # the feature transform for hand clips (ignored for state datasets)
  rotation: euler       # euler (3 values) | 6d (6 values, no gimbal lock)
  include_root: false   # append the wrist position (3 values)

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
      With no data given, the built-in synthetic gestures are made in data/builtin.
    footer: |
      Examples:
        python -m smashg_torch.train gesture=ok
        python -m smashg_torch.train gesture=all model=krr model.params.gamma=0.02
        python -m smashg_torch.train +experiment=study
        python -m smashg_torch.train data.path=my_dataset data.generate=false data.holdout=0
