"""Synthesis: new instances of a gesture from a trained dynamics model.

In: a :class:`~smashg_torch.dynamics.GestureModel` and start states (noisy copies of a real
clip's first valid frame). Out: state trajectories and their keypoints
(:class:`~smashg_torch.synthesis.instances.Synthesis`), written as a dataset.
"""
from .instances import NOISE_MODES, PROJECTIONS, Synthesis, first_valid, project_bones, rollout, start_noise, synthesize

__all__ = ["NOISE_MODES", "PROJECTIONS", "Synthesis", "first_valid", "project_bones", "rollout", "start_noise", "synthesize"]
