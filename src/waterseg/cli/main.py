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
from waterseg.errors import WatersegError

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


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script. Exit codes: 0 ok (every frame succeeded), 1 a failed run (no frame
    succeeded), 2 usage, 3 data, 4 calibration, 5 a missing extra, 6 some frames failed (summary.json lists
    them), 130 interrupted; errors are one line on stderr."""
    try:
        rc = app(args=argv, standalone_mode=False)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except SystemExit as exc:
        return int(exc.code or 0)
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return 130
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
            err_console.print(f"[bold red]error:[/] {escape(str(exc))}", highlight=False, soft_wrap=True)
            return exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
