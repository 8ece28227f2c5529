"""Command-line interface (typer). Thin: parse, call one library function, map errors to exit codes.

Layer: applications. It imports from its own layer and the ones below (core, building blocks, inputs and
results, algorithms, pipelines and tasks, outputs, the run); never from above (tests/test_architecture.py's
LAYERS)."""
