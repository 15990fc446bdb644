"""Figures that read: the legend of the faint per-gesture scatters shows each gesture's marker
at full strength."""
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from smashg_torch.analysis.plots import _scatter, fit_plane, legend  # noqa: E402


def test_the_legend_of_faint_scatters_draws_opaque_markers():
    rng = np.random.default_rng(0)
    frames = {g: rng.normal(size=(40, 6)) + i for i, g in enumerate(("paper", "ok", "thumbs_up"))}
    pca = fit_plane(np.concatenate(list(frames.values())))
    fig, ax = plt.subplots()
    _scatter(ax, pca, frames, alpha=0.2)
    leg = legend(ax)
    handles = getattr(leg, "legend_handles", None) or leg.legendHandles
    assert len(handles) == 3
    for h in handles:
        assert h.get_alpha() == 1.0, "a gesture's legend marker is as faint as its scatter"
    # and on the canvas: each legend marker's pixels are as dark as its colour, not washed out
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)
    box = leg.get_window_extent()
    h_px = img.shape[0]
    crop = img[int(h_px - box.y1):int(h_px - box.y0), int(box.x0):int(box.x1)]
    first = np.array([0x1F, 0x77, 0xB4])  # tab10's first colour, the first gesture's
    assert (np.abs(crop - first).max(axis=2) < 40).sum() >= 4, "no full-strength marker of the first gesture in the legend"
    plt.close(fig)
