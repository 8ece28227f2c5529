"""One exception hierarchy for the whole package.

Library code raises these; the CLI turns them into one clear line and a non-zero exit code.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "EXIT_PARTIAL",
    "CalibrationError",
    "ConfigError",
    "DataError",
    "DependencyError",
    "FrameError",
    "WatersegError",
]


#: exit code of a run in which some frames failed and others succeeded (like rsync's "partial transfer");
#: summary.json lists the failed frames. 0 means every frame succeeded, 1 that none did.
EXIT_PARTIAL = 6


class WatersegError(Exception):
    """Root of every error waterseg raises on purpose."""

    exit_code: int = 1


class ConfigError(WatersegError, ValueError):
    """A configuration value or preset name is invalid."""

    exit_code = 2


class DataError(WatersegError):
    """A dataset file is missing, unreadable or malformed."""

    exit_code = 3

    def __init__(self, message: str, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        super().__init__(f"{self.path}: {message}" if self.path is not None else message)


class CalibrationError(WatersegError):
    """A calibration file is malformed.

    The message names the file, the key and the problem, e.g.
    ``calib/000000.txt: key 'P2': expected 12 values, got 11``.
    """

    exit_code = 4

    def __init__(self, problem: str, path: str | Path | None = None, key: str | None = None) -> None:
        self.path = None if path is None else Path(path)
        self.key = key
        self.problem = problem
        parts = []
        if self.path is not None:
            parts.append(str(self.path))
        if key is not None:
            parts.append(f"key '{key}'")
        parts.append(problem)
        super().__init__(": ".join(parts))


class DependencyError(WatersegError, ImportError):
    """An optional dependency (an extra) is needed but not installed."""

    exit_code = 5

    def __init__(self, package: str, extra: str, feature: str) -> None:
        self.package = package
        self.extra = extra
        super().__init__(
            f"{feature} needs the optional package '{package}': "
            f"pip install -c constraints.txt 'waterseg[{extra}]'"
        )


class FrameError(DataError):
    """One frame of a sequence cannot be processed (its size does not fit the calibration, ...): that
    frame is logged with ``status`` and the run goes on. On the run's first frame it is a set-up error."""

    def __init__(self, message: str, status: str = "failed", path: str | Path | None = None) -> None:
        self.status = status
        super().__init__(message, path)
