# @package _global_
# The original study's setting: kernel ridge on next states, as its code did.
#   python -m smashg_torch.train +experiment=study gesture=all
defaults:
  - override /model: krr
model:
  params:
    alpha: 0.1
    gamma: 0.01
    target: next
