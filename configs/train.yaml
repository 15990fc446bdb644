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
