"""Exceptions raised by woolview; every one carries a message fit for a user."""

from __future__ import annotations


class WoolviewError(Exception):
    """Base class for errors that describe bad input or an impossible request."""


class ImageLoadError(WoolviewError):
    """An image file is missing, unreadable or of an unsupported kind."""


class ImageMismatchError(WoolviewError):
    """The before and after images cannot be registered together (size, channels)."""


class EmptyMaskError(WoolviewError):
    """A fleece mask (or another required mask) has no foreground."""


class TooFewMatchesError(WoolviewError):
    """Not enough correspondences survive to fit the requested model."""


class ConfigError(WoolviewError):
    """A configuration value or preset is invalid."""


class DatasetError(WoolviewError):
    """A dataset folder does not follow the expected layout."""


class OutputError(WoolviewError):
    """An output folder cannot take the results: it is a file, not writable, or an
    output would overwrite one of the inputs."""


class IncompleteResultError(WoolviewError):
    """A result folder is incomplete, damaged or unverified (no manifest, a file
    missing or changed since it was written)."""

class Cancelled(Exception):
    """The run was cancelled by the caller.

    Not a :class:`WoolviewError`: a cancel is no bad input, so code that records
    a failing pair and goes on (evaluation, training, batch) lets it through and
    the whole run stops.
    """

