"""The rendering error a user can cause and fix (bad input, missing backend)."""
from ..errors import SmashgError


class RenderError(SmashgError):
    """A mesh, keypoints, backend or output that cannot be rendered or written."""
