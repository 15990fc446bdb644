"""Errors that a user can cause and fix; the command-line entry points print them as one line."""


class SmashgError(Exception):
    """Base class: a problem with the user's input, data or configuration."""


class DatasetError(SmashgError):
    """A dataset or clip file is missing, malformed or inconsistent."""


class ConfigError(SmashgError):
    """A configuration value is unknown or out of range."""


class RenderError(SmashgError):
    """A mesh, keypoints, backend or output that cannot be rendered or written."""
