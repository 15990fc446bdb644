# Neural ODE: an MLP field dz/dt = f(z) trained by integrating k-frame windows of the clips (multiple shooting)
name: node
params:
  hidden: [32]          # hidden layer sizes
  activation: softplus  # tanh | softplus | silu
  window: 4             # k: frames integrated from each window's true first frame
  solver: rk4           # training solver, one step per frame: euler | midpoint | rk4 | dopri5
  warm_epochs: 50       # epochs of the one-step warm start (0: none)
  epochs: null          # epochs of the k-step phase (null: trainer.max_epochs)
  weight_decay: 0.01    # Adam's L2 penalty for this model (null: trainer.weight_decay); keeps the field off the jitter
  seed: 0               # initial weights
