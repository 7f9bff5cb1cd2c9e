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


class SourceError(FacecapError):
    """A camera, microphone or media file cannot be opened, or stopped delivering."""


class StorageError(SessionError):
    """The operating system refused to write a session (disk full, I/O error).

    Attributes
    ----------
    errno : int or None
        The OS error number (``errno.ENOSPC`` for a full disk).
    """

    def __init__(self, message: str, errno: int | None = None) -> None:
        super().__init__(message)
        self.errno = errno


class RecordError(FacecapError):
    """A recording stopped early because of a fault; the file was finished as far as it goes.

    Attributes
    ----------
    result : facecap.record.RecordResult or None
        What was recorded before the fault.
    """

    def __init__(self, message: str, result: object = None) -> None:
        super().__init__(message)
        self.result = result


class LoadError(FacecapError):
    """A take's output files are missing, incomplete or malformed; the message names the file
    (and line) and says what to do."""


class FacecapWarning(UserWarning):
    """Something was recovered from, but the user should know (e.g. a truncated file)."""


def check_fields(obj: object, prefix: str, checks: list[tuple[str, bool, str]]) -> None:
    """Raise ParameterError for the first failed check: "<prefix><field> = <value> must be <want>".

    `checks` holds (field name, passed, what the value must be) for a parameter dataclass.
    """
    for name, ok, want in checks:
        if not ok:
            raise ParameterError(f"{prefix}{name} = {getattr(obj, name)!r} must be {want}")


def check_finite(obj: object, prefix: str) -> None:
    """Raise ParameterError for the first field of dataclass `obj` holding a float (alone or in
    a tuple) that is NaN or infinite: "<prefix><field> = nan must be a finite number"."""
    import dataclasses
    import math

    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        items = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in items):
            raise ParameterError(f"{prefix}{f.name} = {value!r} must be a finite number")
