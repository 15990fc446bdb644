# The built-in synthetic gestures (made on first use). Point path at your own dataset
# folder (see docs/dataset-format.md) to train on it; set generate: false then.
path: data/builtin
generate: true          # make the built-in data at `path` if it is absent
n_clips: 9              # clips per gesture when generating
seed: 0                 # generator seed
holdout: 2              # last N clips of each label are held out for evaluation
