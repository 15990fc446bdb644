# The built-in gestures as the camera sees them (shipped with the package): each built-in clip
# rendered to video under its own appearance and read back by the shipped pose network, with
# the generator's truth beside it (smashg_torch/data/camera.py; regenerate it with
# python -m smashg_torch.data.camera --out DIR). data=builtin is the noise-free generator.
path: package:camera
generate: false         # shipped: nothing to make
n_clips: 9              # clips per gesture in the shipped data
seed: 0                 # its generator seed
holdout: 2              # last N clips of each label are held out for evaluation
