# Euclideanizing flow: dx/dt = -J_phi(x)^{-1} K (phi(x) - phi(x*)), phi a stack of affine coupling
# layers, K > 0 diagonal; every start converges to the end state x* (see smashg_torch/dynamics/eflow.py)
name: eflow
params:
  layers: 8             # coupling layers of phi
  hidden: 32            # width of each layer's tanh hidden layer (shared by s and t)
  scale: 1.0            # |s| <= scale: each layer scales by at most exp(scale)
  init_scale: 1.0       # std of the hidden layer's input weights (1 / lengthscale, standardised units)
  window: 16            # k: frames predicted in closed form from each window's first frame
  velocity_weight: 0.0  # weight of the velocity-matching term (f vs central differences)
  epochs: 60            # training epochs (null: trainer.max_epochs); early stopping on held-out clips
  lr: 0.01              # Adam learning rate (null: trainer.lr)
  weight_decay: 0.0     # Adam's L2 penalty (null: trainer.weight_decay)
  batch_size: 64        # windows per step (null: trainer.batch_size)
  solver: rk4           # integrator at evaluation time, one step per frame
  seed: 0               # permutations and initial weights
  subspace: 4           # the flow acts on at most this many principal directions around the end state; the rest decays linearly (null: all)
