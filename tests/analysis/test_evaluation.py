"""Held-out metrics (analysis.evaluation): settling of long rollouts."""
import numpy as np

from smashg_torch.analysis.evaluation import end_states, settling
from smashg_torch.data.dataset import Clip, Dataset
from smashg_torch.dynamics.fitting import fit_models


def test_settling_tells_a_motion_that_stops_from_one_that_goes_on():
    rng = np.random.default_rng(0)
    t = np.arange(30.0)[:, None]
    stops = [np.hstack([3 * np.exp(-t / 4), 2 * np.exp(-t / 5)]) + 0.01 * rng.standard_normal((30, 2)) for _ in range(4)]
    goes = [np.hstack([0.1 * t, -0.05 * t]) + 0.01 * rng.standard_normal((30, 2)) for _ in range(4)]
    ds = Dataset([Clip(f"s{i}", "stops", np.ones(30, bool), states=x) for i, x in enumerate(stops)]
                 + [Clip(f"g{i}", "goes", np.ones(30, bool), states=x) for i, x in enumerate(goes)], ["stops", "goes"])
    models = fit_models(ds, ["stops", "goes"], "krr", spec=None, standardizer={"per": "label"})
    s = settling(models["stops"], ds.clips[0], end_states(models["stops"], ds.by_label("stops")))
    g = settling(models["goes"], ds.clips[4], end_states(models["goes"], ds.by_label("goes")))
    # the decays start 3.6 units from where they end; the lines travel 3.3 units per clip
    assert s["drift"] < 0.3 and s["end_long"] < 0.3
    assert g["drift"] > 10 * s["drift"] and g["end_long"] > 10 * g["end_spread"]
