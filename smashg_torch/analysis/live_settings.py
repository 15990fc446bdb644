"""The settings of live recognition (:class:`LiveSettings`), in a module without torch, so that
``python -m smashg_torch.live --help`` shows their defaults at once; :mod:`.live` uses them."""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import SmashgError


@dataclass
class LiveSettings:
    window: int = 12  # model frames in the sliding window
    min_frames: int = 8  # frames after the onset before a decision may come
    confidence: float = 0.9  # least confidence for a decision
    hold: int = 2  # frames in a row with the same confident best
    onset_mm: float = 15.0  # distance from the resting pose (mm) that starts a gesture
    rest: int = 3  # resting frames averaged into the reference pose (and scored before the onset)
    confirm: int = 2  # frames in a row beyond onset_mm that make an onset (the first of them is the onset)
    settle: int = 20  # frames a resting hand must stay still at another place to become the reference there
    still_mm: float = 3.0  # the most a hand may move (mm, between the halves of `settle` frames) and be still
    rest_frames: int = 6  # still frames after a decision before the next gesture; frames without a hand that forget the reference
    model_fps: float = 15.0

    def check(self) -> "LiveSettings":
        for name in ("window", "min_frames", "hold", "rest", "rest_frames", "confirm"):
            if int(getattr(self, name)) < 1:
                raise SmashgError(f"live setting {name} must be at least 1, got {getattr(self, name)}")
        if int(self.settle) < 4:
            raise SmashgError(f"live setting settle must be at least 4 frames (two halves of 2), got {self.settle}")
        if not self.still_mm > 0:
            raise SmashgError(f"live setting still_mm must be positive, got {self.still_mm}")
        if self.window < 3:
            raise SmashgError(f"the sliding window needs at least 3 frames, got {self.window}")
        if not 0.5 <= self.confidence < 1.0:
            raise SmashgError(f"confidence threshold must be in [0.5, 1), got {self.confidence}")
        if not (self.onset_mm > 0 and self.model_fps > 0):
            raise SmashgError("onset_mm and model_fps must be positive")
        return self
