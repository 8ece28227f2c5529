"""The ``waterseg`` command: the typer app (:mod:`waterseg.cli._common`) with its command groups
(:mod:`~waterseg.cli.run`, :mod:`~waterseg.cli.train`, :mod:`~waterseg.cli.tools`), and ``main()``, which
turns every error into one line and an exit code."""

from __future__ import annotations

import sys
from typing import Any

import typer
from rich.markup import escape

import waterseg.cli.export
import waterseg.cli.run
import waterseg.cli.tools
import waterseg.cli.train  # noqa: F401 - the command groups register themselves on the app
from waterseg.cli._common import app, err_console
from waterseg.errors import EXIT_INTERNAL, WatersegError, os_error

__all__ = ["app", "main"]


def _click_modules() -> list[Any]:
    """The click exception modules in use: typer >= 0.16 vendors its own click as ``typer._click``."""
    import importlib

    mods = []
    for name in ("typer._click.exceptions", "typer.exceptions", "click.exceptions"):
        try:
            mods.append(importlib.import_module(name))
        except ImportError:
            continue
    return mods


def _debug(argv: list[str]) -> tuple[list[str], bool]:
    """``--debug`` (anywhere before a lone ``--``) or WATERSEG_DEBUG=1: errors show their traceback."""
    import os

    end = argv.index("--") if "--" in argv else len(argv)
    on = "--debug" in argv[:end] or os.environ.get("WATERSEG_DEBUG", "") not in ("", "0")
    return [a for i, a in enumerate(argv) if not (a == "--debug" and i < end)], on


def _fail(exc: BaseException, message: str, code: int, debug: bool) -> int:
    if debug:
        import traceback

        traceback.print_exception(exc, file=sys.stderr)
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return code


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script. Exit codes: 0 ok (every frame succeeded), 1 a failed run (no frame
    succeeded), 2 usage, 3 data, 4 calibration, 5 a missing extra, 6 some frames failed (summary.json lists
    them), 7 no space left on the device, 8 a read-only or forbidden place, 9 out of memory, 70 an error
    waterseg did not expect (a bug), 130 interrupted; errors are one line on stderr (``--debug``: with
    the traceback)."""
    argv, debug = _debug(list(sys.argv[1:] if argv is None else argv))
    try:
        return _main(argv, debug)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return 130


def _main(argv: list[str], debug: bool) -> int:
    try:
        rc = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        for mod in _click_modules():
            if isinstance(exc, getattr(mod, "Abort", ())):
                err_console.print("aborted")
                return 130
            if isinstance(exc, getattr(mod, "NoArgsIsHelpError", ())):
                ctx = getattr(exc, "ctx", None)
                if ctx is not None:
                    typer.echo(ctx.get_help(), err=True)
                return 2
            if isinstance(exc, getattr(mod, "ClickException", ())):
                exc.show()  # type: ignore[attr-defined]
                return int(getattr(exc, "exit_code", 2) or 2)
        if isinstance(exc, WatersegError):
            return _fail(exc, str(exc), exc.exit_code, debug)
        if isinstance(exc, OSError):
            err = os_error(exc)
            return _fail(exc, str(err), err.exit_code, debug)
        if isinstance(exc, MemoryError):
            return _fail(exc, "out of memory (try a smaller --size, or fewer frames at once)", 9, debug)
        where = "".join(f" at {f.filename.rsplit('/', 1)[-1]}:{f.lineno}" for f in _last_frame(exc))
        return _fail(
            exc,
            f"unexpected {type(exc).__name__}: {exc}{where} (a bug in waterseg: run again with --debug for "
            "the traceback, and please report it)",
            EXIT_INTERNAL,
            debug,
        )
    return rc if isinstance(rc, int) else 0


def _last_frame(exc: BaseException) -> list[Any]:
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    return list(frames[-1:])


if __name__ == "__main__":
    sys.exit(main())
