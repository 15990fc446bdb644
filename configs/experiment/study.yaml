# @package _global_
# The original study's setting: kernel ridge on next states, as its code did.
#   python -m smashg_torch.train +experiment=study gesture=all
# A StandardScaler per gesture fitted on the pair inputs, kernel ridge (rbf, alpha 0.1,
# gamma 0.01) on next states; rollouts with the map (Euler, delta 1) then equal its code.
defaults:
  - override /model: krr
model:
  params:
    alpha: 0.1
    gamma: 0.01
    target: next
standardizer:
  per: label
  fit_on: inputs
  constant: sklearn
