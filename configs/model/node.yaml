# Neural ODE: an MLP field dz/dt = f(z) trained by integrating k-frame windows of the clips (multiple shooting)
# Defaults chosen by an inner split of the training clips only, never the evaluation clips: on the built-in
# hand data, the last 2 clips of each gesture (data.holdout=2) set aside, 3 folds of the other 7, mean over
# 6 gestures x 3 folds of the rollout DTW (one-step) in mm:  hidden [32]: wd 0.001 34.76 (14.35), 0.01 18.76
# (10.58), 0.1 20.33 (11.04);  hidden [64]: 0.001 22.98 (12.56), 0.01 17.54 (10.58, chosen), 0.1 21.62 (11.18);
# window 8 no better (18.75 / 22.00); seed 1: [32] 19.95, [64] 17.27. No-motion one-step: 11.33.
# 4 LASA development shapes (demo 7 set aside): wd 0.01 best again, width indifferent ([32] 7.72, [64] 7.76 mm).
#   python experiments/tune_inner.py --model node --data data/builtin \
#     --grid '{"hidden": [[32], [64]], "weight_decay": [0.001, 0.01, 0.1]}'
name: node
params:
  hidden: [64]          # hidden layer sizes
  activation: softplus  # tanh | softplus | silu
  window: 4             # k: frames integrated from each window's true first frame
  solver: rk4           # training solver, one step per frame: euler | midpoint | rk4 | dopri5
  warm_epochs: 50       # epochs of the one-step warm start (0: none)
  epochs: null          # epochs of the k-step phase (null: trainer.max_epochs)
  weight_decay: 0.01    # Adam's L2 penalty for this model (null: trainer.weight_decay); keeps the field off the jitter
  seed: 0               # initial weights
