"""Command-line interface (typer). Thin: parse, call one library function, map errors to exit codes."""
