"""Errors of the bag layer."""

from hev_ems.errors import HevEmsError


class BagError(HevEmsError, ValueError):
    """A bag cannot be written or read: the message names the file or topic and what is wrong."""
