# Ridge regression of y[t+1]-y[t] on random Fourier features of the RBF kernel (approximates krr)
name: rff
params:
  n_features: 1000      # M random features; more -> closer to krr with the same gamma, alpha
  gamma: 0.01           # RBF kernel exp(-gamma |x-x'|^2), as for krr
  alpha: 0.1            # ridge penalty, as for krr
  seed: 0               # draws the random features
  finetune: false       # true: learn per-dimension lengthscales (+ weights) by gradient descent (trainer settings)
