"""Errors and warnings that a user of ctkit can cause and act on.

Every error raised for something the caller controls (a path, a parameter,
the content of a file) is a :class:`CTKitError`. Its message names the file,
slice or parameter at fault and says what to do about it.
"""

from __future__ import annotations

__all__ = [
    "CTKitError",
    "Cancelled",
    "CTKitWarning",
    "InputError",
    "DicomError",
    "MissingDataError",
    "MissingDependencyError",
    "ParameterError",
    "PlateError",
    "SolidFitError",
    "GzipDamage",
    "MeshingCancelled",
    "CalculixError",
    "SolveCancelled",
    "FitCancelled",
    "OutputError",
    "Stopped",
]


class CTKitError(Exception):
    """Base class of every error a ctkit user can cause."""


class InputError(CTKitError, ValueError):
    """A file or folder cannot be read as a CT volume (see the message)."""


class DicomError(InputError):
    """A DICOM folder or series is empty, incomplete or inconsistent."""


class ParameterError(CTKitError, ValueError):
    """A parameter value is outside what the function accepts."""


class OutputError(CTKitError, OSError):
    """An output folder or file cannot be written: it is a file, read-only, full, in use, or the input."""

    def __str__(self) -> str:  # OSError's own formatting would add "[Errno ...]"
        return str(self.args[0]) if self.args else ""


class Stopped(BaseException):
    """A stop signal (SIGTERM, SIGINT, SIGHUP) reached the ``ctkit`` command: unwind, tidy up, exit 128 + signal.

    A ``BaseException`` (like ``KeyboardInterrupt``), so that no ``except Exception`` on the way swallows it.
    """

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class MissingDataError(CTKitError, FileNotFoundError):
    """Sample data that is installed separately is not on this machine."""


class MissingDependencyError(CTKitError, ImportError):
    """An optional dependency is needed for this feature; the message names the extra."""


class Cancelled(CTKitError):
    """A ``progress(fraction, message)`` callback returned ``False``: the work stopped, nothing was written."""


class GzipDamage(InputError):
    """A gzip stream is truncated or damaged (the message names the file)."""


class MeshingCancelled(Cancelled):
    """The ``progress`` callback of :func:`ctkit.mesh.tetrahedralize` returned ``False``."""


class CalculixError(CTKitError):
    """ccx stopped with an error; ``.run`` holds the :class:`ctkit.fe.CalculixRun` (log, paths).

    The message ends with the path of ccx's full log while that file exists;
    once its folder is gone (a temporary work folder) it says so instead of
    pointing at a deleted file.
    """

    def __init__(self, message: str, run=None):
        super().__init__(message)
        self.run = run

    def __str__(self) -> str:
        from pathlib import Path

        message = super().__str__()
        log = getattr(self.run, "log_path", None)
        if log is None:
            return message
        if Path(log).is_file():
            return f"{message} Full log: {log}"
        return f"{message} (ccx's files were in a temporary folder, now removed: pass workdir= to keep them)"


class SolveCancelled(CalculixError, Cancelled):
    """The ``progress`` callback of :func:`ctkit.fe.run_calculix` returned ``False``: ccx was stopped."""


class FitCancelled(Cancelled):
    """The ``progress`` callback of :func:`ctkit.solid.fit_nurbs` returned ``False``."""


class SolidFitError(InputError):
    """:func:`ctkit.solid.fit_nurbs` could not fit patches close enough to the surface: the solid would
    misrepresent the bone (its deviation or volume beyond the limits given)."""


class PlateError(ParameterError):
    """A compression test's plate would load a handful of nodes (a point load), or the mesh is in
    pieces the plates cannot hold (:mod:`ctkit.fe.contact`)."""


class CTKitWarning(UserWarning):
    """Something suspicious that does not stop the work (a non-CT modality...)."""
