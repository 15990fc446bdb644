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
  # Regularisation against memorising demonstrations (MAP hyperparameters, not maximum likelihood).
  # Chosen ONLY on an inner split of LASA handwriting (20 development shapes, 100 steps per demo):
  # per shape fit on 5 of demos 0-5, score the rollout from the 6th's first point against it (DTW,
  # mm/step; one inner fold per shape, fold (k mod 6) for the k-th shape); demo 6 and the other 10
  # shapes never used. Mean (median) over the 20 shapes; kernel ridge (defaults) 3.84 (2.71):
  #   no floor, no prior (the old GP) 11.80 (2.76); noise_floor 0.01 9.57, 0.03 9.13, 0.1 7.09, 0.3 4.53;
  #   lengthscale prior only (1.41 or 2.83, sd 0.5) 12.11, 11.51;
  #   floor 0.03 + prior 1.41/sd 0.5 10.12; 0.1 + 1.41/0.5 5.34; 0.3 + 1.41/0.5 3.60;
  #   0.1 + 2.0/0.25 7.10; 0.1 + 3.0/0.25 3.79; 0.3 + 2.0/0.25 2.92 (1.47); 0.3 + 3.0/0.25 2.74 (1.51);
  #   0.5 + 2.0/0.25 2.40 (1.52)  <- the defaults
  # (python experiments/tune_gp.py inner --offsets 0 --config '[{"noise_floor": 0.5, ...}, ...]')
  # Check afterwards (not used to choose), fit on demos 0-5, DTW on held-out demo 6 / on training:
  #   this GP 3.99 / 1.96, the old GP 13.62 / 1.75, kernel ridge 5.53 / 3.91 (tune_gp.py outer)
  noise_floor: 0.5      # lower bound on each output's noise variance, as a fraction of its step variance
  lengthscale_prior: 2.0  # median of a log-normal prior on each ARD lengthscale, in units of sqrt(D) (null: none)
  lengthscale_prior_sd: 0.25  # its log standard deviation
  outputscale_prior_sd: null  # log-sd of a log-normal prior (median 1) on the outputscale (null: none; not tuned)
