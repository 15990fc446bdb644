# Gaussian-process regression of y[t+1]-y[t] on standardised y[t] (gpytorch): one GP per feature,
# ARD RBF kernel, constant mean, Gaussian noise; the posterior mean is the vector field
name: gp
params:
  method: auto          # exact | variational (sparse, inducing points) | auto: exact up to max_exact pairs
  max_exact: 800        # auto fits exactly up to this many training pairs
  inducing: 128         # inducing points of the variational GP (k-means of the inputs, then learned)
  epochs: null          # Adam epochs for the hyperparameters (null: 60 full-batch steps exact, 20 passes variational)
  lr: 0.1               # Adam learning rate (null: trainer.lr)
  init_lengthscale: null  # initial lengthscale in standardised units (null: sqrt(D))
  init_noise: 0.1       # initial noise variance, as a fraction of each feature's step variance
  batch_size: null      # minibatch of the variational ELBO (null: trainer.batch_size)
  validate: false       # true: early stopping on held-out clips (trainer.val_clips); false: all clips train
  threads: 1            # torch threads while fitting (null: torch's default; 1 is fastest on small machines)
