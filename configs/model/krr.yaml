# RBF kernel ridge regression of y[t+1] - y[t] on standardised y[t] (the study's reference)
name: krr
params:
  alpha: 0.1
  gamma: 0.01
  kernel: rbf           # rbf | laplacian | linear
  target: residual      # residual: fit y[t+1]-y[t];  next: fit y[t+1] (the study's code)
