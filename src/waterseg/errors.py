"""One exception hierarchy for the whole package.

Library code raises these; the CLI turns them into one clear line and a non-zero exit code.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "EXIT_INTERNAL",
    "EXIT_NOT_WRITABLE",
    "EXIT_NO_SPACE",
    "EXIT_OUT_OF_MEMORY",
    "EXIT_PARTIAL",
    "CalibrationError",
    "ConfigError",
    "DataError",
    "DependencyError",
    "FrameError",
    "WatersegError",
    "WriteError",
    "os_error",
]


#: exit code of a run in which some frames failed and others succeeded (like rsync's "partial transfer");
#: summary.json lists the failed frames. 0 means every frame succeeded, 1 that none did.
EXIT_PARTIAL = 6
#: no space left on the device (ENOSPC, EDQUOT) while writing
EXIT_NO_SPACE = 7
#: a file or folder that may not be written: a read-only file system (EROFS), no permission (EACCES, EPERM)
EXIT_NOT_WRITABLE = 8
#: the machine ran out of memory
EXIT_OUT_OF_MEMORY = 9
#: an error waterseg did not expect (a bug: ``waterseg --debug ...`` shows its traceback; please report it)
EXIT_INTERNAL = 70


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


class WriteError(DataError):
    """A file that could not be written or read (an OSError): one line naming it, with an exit code by its
    cause: :data:`EXIT_NO_SPACE` for a full disk, :data:`EXIT_NOT_WRITABLE` for a read-only file system or
    no permission, 3 otherwise."""

    def __init__(self, message: str, path: str | Path | None = None, errno: int | None = None) -> None:
        import errno as codes

        self.errno = errno
        if errno in (codes.ENOSPC, getattr(codes, "EDQUOT", -1)):
            self.exit_code = EXIT_NO_SPACE
        elif errno in (codes.EROFS, codes.EACCES, codes.EPERM):
            self.exit_code = EXIT_NOT_WRITABLE
        super().__init__(message, path)


def os_error(exc: OSError, doing: str = "", hint: str = "") -> WriteError:
    """``exc`` as one line: what was being done, why it failed (the system's words), the file, a hint."""
    import errno as codes

    why = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno in (codes.ENOSPC, getattr(codes, "EDQUOT", -1)):
        why = "no space left on the device"
    elif exc.errno == codes.EROFS:
        why = "the file system is read-only"
    elif exc.errno in (codes.EACCES, codes.EPERM):
        why = "permission denied"
    message = f"{doing}: {why}" if doing else why
    if hint:
        message += f"; {hint}"
    return WriteError(message, exc.filename, exc.errno)
