"""Synthesis: new instances of a gesture from a trained dynamics model.

In: a :class:`~smashg_torch.dynamics.GestureModel` and start states (noisy copies of a real
clip's first valid frame). Out: state trajectories and their keypoints
(:class:`~smashg_torch.synthesis.instances.Synthesis`), written as a dataset.

- :mod:`.instances`: the rollout itself (:func:`synthesize`, :func:`rollout`, start noise, bone projection);
- :mod:`.setup`: a checkpoint, its dataset and the start clips (:func:`~.setup.load_setup`), the limits and checks;
- :mod:`.run`: a whole ``rollout`` command run, settings in, output folder out (:func:`~.run.run_rollouts`).
- :mod:`.posterior`: trajectories sampled from a model's posterior (:func:`~.posterior.sample_rollout`, ``rollout --sample posterior``).
"""
from .instances import NOISE_MODES, PROJECTIONS, Synthesis, first_valid, project_bones, rollout, start_noise, synthesize

__all__ = ["NOISE_MODES", "PROJECTIONS", "Synthesis", "first_valid", "project_bones", "rollout", "start_noise", "synthesize"]
