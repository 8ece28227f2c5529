"""Fleet scale: many sequences (a day's bags, a benchmark's sequences, thousands of simulator seeds)
through one pipeline, on this machine or on a Ray cluster, resumable, equal to a serial run.

- :func:`discover_fleet`: what a fleet is (a folder of inputs, a list of them);
- :func:`run_fleet`: ``waterseg run <kind> --input FLEET --engine local|ray``;
- :func:`simulate_seeds`: ``waterseg simulate --seeds A-B --engine ...``;
- :func:`evaluate_fleet`: ``waterseg eval`` of a fleet's predictions, one job per sequence;
- :mod:`waterseg.fleet.engines`: the engines (``local``: one process; ``ray``: Ray Core actors).

Layer: applications. It imports from its own layer and the ones below (core, building blocks, inputs and
results, algorithms, pipelines and tasks, outputs, the run); never from above (tests/test_architecture.py's
LAYERS).
"""

from waterseg.fleet.discover import FleetEntry, discover_fleet, is_fleet
from waterseg.fleet.engines import ENGINES, EngineOptions, WorkerContext, execute
from waterseg.fleet.run import SequenceJob, fleet_status, read_fleet, run_fleet

__all__ = [
    "ENGINES",
    "EngineOptions",
    "FleetEntry",
    "SequenceJob",
    "WorkerContext",
    "discover_fleet",
    "execute",
    "fleet_status",
    "is_fleet",
    "read_fleet",
    "run_fleet",
]
