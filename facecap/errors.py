"""Errors a user can cause, and warnings they should see.

Every message names the file, frame or option at fault and says what to do; the CLI prints it as
one line and exits with code 1.
"""


class FacecapError(Exception):
    """Base of every error caused by input, options or the environment (not by a bug)."""


class SessionError(FacecapError):
    """A session file is missing, unreadable or not what it should be."""


class ParameterError(FacecapError, ValueError):
    """An option or parameter value is out of range or inconsistent."""


class LayoutError(FacecapError):
    """A marker layout file is malformed."""


class FacecapWarning(UserWarning):
    """Something was recovered from, but the user should know (e.g. a truncated file)."""
