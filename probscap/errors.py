"""Every exception probscap raises on purpose.

Each error says what was wrong and what the user can change. They derive
from the built-in exception a caller would naturally catch
(``ValueError`` for bad values, ``ImportError`` for missing packages), so
code that does not know probscap still handles them sensibly.
"""

from __future__ import annotations

__all__ = [
    "ProbscapError",
    "InputError",
    "ConfigError",
    "PluginNotFoundError",
    "MissingDependencyError",
    "DegenerateGeometryError",
    "ConvergenceError",
    "FolderInUseError",
    "ProbscapWarning",
    "IllConditionedWarning",
    "InconsistentConstraintsWarning",
    "NoContourWarning",
    "UnknownLandmarkWarning",
    "SuspectContourWarning",
    "UnreliableReconstructionWarning",
]


class ProbscapError(Exception):
    """Base class of every probscap error."""


class InputError(ProbscapError, ValueError):
    """An argument, array or file does not hold what the function needs."""


class ConfigError(InputError):
    """A configuration file or mapping is invalid.

    The message names the file (when there is one), the key, the value
    received and what would be accepted.
    """

    def __init__(self, message: str, *, file: str | None = None, key: str | None = None):
        self.file = None if file is None else str(file)
        self.key = key
        where = []
        if self.file:
            where.append(self.file)
        if key:
            where.append(f"[{key}]")
        prefix = (" ".join(where) + ": ") if where else ""
        super().__init__(prefix + message)


class PluginNotFoundError(ProbscapError, ValueError):
    """No plugin of that name is installed in the group (or it failed to load)."""


class MissingDependencyError(ProbscapError, ImportError):
    """A known plugin or function needs an optional package that is not installed."""


class DegenerateGeometryError(ProbscapError, ValueError):
    """Geometry that admits no unique answer (coplanar points, parallel rays, ...)."""


class ConvergenceError(ProbscapError, RuntimeError):
    """An iterative method stopped without reaching its tolerance."""


class FolderInUseError(InputError):
    """Another running probscap process holds the output folder (its lock file names it)."""


class ProbscapWarning(UserWarning):
    """Base class of every warning probscap issues on purpose (``warnings.simplefilter("error", ProbscapWarning)``
    makes them errors)."""


class IllConditionedWarning(ProbscapWarning):
    """Geometry with an answer that small errors in the input change a lot."""


class InconsistentConstraintsWarning(ProbscapWarning):
    """Exact (zero-noise) observations contradict each other and were met in the least-squares sense.

    ``residual_mm`` (K,) is by how much the result misses each observation's exact coordinates, mm.
    """

    def __init__(self, message: str, residual_mm=None):
        super().__init__(message)
        self.residual_mm = residual_mm


class NoContourWarning(ProbscapWarning):
    """A detector found no bone in an image and returned empty contours."""


class UnknownLandmarkWarning(ProbscapWarning):
    """Given landmark ids the model does not have were dropped (``[reconstruct] unknown_landmarks = "warn"``)."""


class SuspectContourWarning(NoContourWarning):
    """A detector found a contour that fails its checks: fragmented, cut by the image border, or far from the
    expected area or shape."""


class UnreliableReconstructionWarning(ProbscapWarning):
    """A reconstruction finished but did not pass its own checks (see its diagnostics)."""
