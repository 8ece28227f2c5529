"""The shape of the code, guarded: no import cycle, no module reaching into another's private names, torch
only in the nn modules, and the extension points (a source, a sink) are one function or class plus one
registry line each."""

from __future__ import annotations

import ast
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
#: the modules that may import torch (the nn extra); everything else runs on a core install
NN_MODULES = (
    "waterseg.models",
    "waterseg.train",
    "waterseg.appearance.learned",
    "waterseg.appearance.fastsam",
    "waterseg.lidar.pipeline",
    "waterseg.export",
    "waterseg.info",  # only inside accelerators(), only when torch is installed (`waterseg info` lists devices)
)


def _modules() -> dict[str, tuple[Path, bool]]:
    mods = {}
    for p in (SRC / "waterseg").rglob("*.py"):
        parts = list(p.relative_to(SRC).with_suffix("").parts)
        is_pkg = parts[-1] == "__init__"
        mods[".".join(parts[:-1] if is_pkg else parts)] = (p, is_pkg)
    return mods


MODULES = _modules()


def _package(name: str) -> str:
    return name if MODULES[name][1] else name.rsplit(".", 1)[0]


def _imports(name: str) -> Iterator[tuple[str, str | None, int]]:
    """(module, imported name or None, line) of every import in ``name``, at any depth (lazy ones too)."""
    tree = ast.parse(MODULES[name][0].read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = _package(name).split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for a in node.names:
                yield module, a.name, node.lineno


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for name in MODULES:
        deps = set()
        for module, item, _ in _imports(name):
            if not module.startswith("waterseg"):
                continue
            full = f"{module}.{item}" if item else module
            deps.add(full if full in MODULES else module)
        graph[name] = {d for d in deps if d in MODULES and d != name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycle():
    assert _cycles(_graph()) == []


#: the layer order, lowest first: a package (or root module) imports only from its own layer and those below
#: (lazy and TYPE_CHECKING imports included). ``waterseg/__init__`` is the facade over all of them.
LAYERS: tuple[tuple[str, frozenset[str]], ...] = (
    (
        "core",
        frozenset(
            [
                "_checks",
                "_cm_archs",
                "_shared",
                "_shipped",
                "_version",
                "_yaml",
                "classes",
                "config",
                "errors",
                "io",
                "onnxrt",
                "registry",
                "roles",
                "timing",
                "types",
            ]
        ),
    ),
    (
        "building blocks",
        frozenset(
            [
                "appearance",
                "calibration",
                "data",
                "fusion",
                "geometry",
                "metrics",
                "models",
                "navigation",
                "sim",
                "stream",
                "viz",
            ]
        ),
    ),
    (
        "inputs and results",
        frozenset(["results", "run_config", "sources"]),
    ),
    ("algorithms", frozenset(["lidar", "mono", "stereo"])),
    ("pipelines and tasks", frozenset(["export", "pipelines", "train"])),
    ("outputs", frozenset(["info", "ros2", "sinks"])),
    ("the run", frozenset(["evaluation", "run"])),
    ("applications", frozenset(["cli", "demo", "fleet"])),
)


def _top(module: str) -> str:
    """The package (or root module) a module belongs to: ``waterseg.stereo.rwps`` -> ``stereo``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "waterseg"


def _package_graph() -> dict[str, dict[str, list[str]]]:
    """package -> package it imports -> the module imports that make the arrow (the facade left out)."""
    out: dict[str, dict[str, list[str]]] = {}
    for a, deps in _graph().items():
        pa = _top(a)
        if pa == "waterseg":
            continue
        out.setdefault(pa, {})
        for d in deps:
            pd = _top(d)
            if pd not in (pa, "waterseg"):
                out[pa].setdefault(pd, []).append(f"{a} -> {d}")
    return out


def test_no_import_cycle_between_packages():
    """Counting lazy imports, no two packages import each other, however far round."""
    graph = _package_graph()
    cycles = _cycles({p: set(ds) for p, ds in graph.items()})
    arrows = [arrow for c in cycles for p in c for q in c if q in graph[p] for arrow in graph[p][q]]
    assert cycles == [], arrows


def test_every_package_has_a_layer_and_imports_none_above_it():
    layer = {p: i for i, (_, members) in enumerate(LAYERS) for p in members}
    graph = _package_graph()
    assert sorted(set(graph) - set(layer)) == [], "a new package: give it a layer in LAYERS"
    assert sorted(set(layer) - set(graph)) == [], "LAYERS names a package that is gone"
    up = [
        f"{arrow} ({LAYERS[layer[p]][0]} imports {LAYERS[layer[q]][0]})"
        for p, deps in graph.items()
        for q, arrows in deps.items()
        if layer[q] > layer[p]
        for arrow in arrows
    ]
    assert up == []


def test_every_package_says_what_it_owns_and_its_layer():
    """Each package's ``__init__`` docstring says what it owns and names its layer (what it may import)."""
    bad = []
    for layer, members in LAYERS:
        for pkg in members:
            name = f"waterseg.{pkg}"
            if name not in MODULES or not MODULES[name][1]:
                continue  # a root module: its own docstring says what it is
            doc = ast.get_docstring(ast.parse(MODULES[name][0].read_text(encoding="utf-8"))) or ""
            if f"Layer: {layer}." not in doc.replace("\n", " ") or len(doc) < 80:
                bad.append(f"{name}: its docstring should say what it owns and 'Layer: {layer}.'")
    assert bad == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_module_reaches_into_another_modules_private_names():
    bad = []
    for name in MODULES:
        for module, item, line in _imports(name):
            if not module.startswith("waterseg") or module == name:
                continue
            full = f"{module}.{item}" if item else module
            # a private module (waterseg.x._y) belongs to its package x; the root's own (waterseg._version)
            # to all of waterseg
            target = full if full in MODULES else module
            last = target.rsplit(".", 1)[-1]
            if target in MODULES and last.startswith("_") and not last.startswith("__"):
                owner = target.rsplit(".", 1)[0]
                if owner != "waterseg" and not (name == owner or name.startswith(owner + ".")):
                    bad.append(f"{name}:{line} imports the private module {target}")
            # a private name of a module: only from the same sub-package (never across top-level modules)
            if item and item.startswith("_") and not item.startswith("__") and full not in MODULES:
                same = _package(name) == _package(module) and _package(module) != "waterseg"
                if not same:
                    bad.append(f"{name}:{line} imports {module}.{item}")
    assert bad == []


def test_torch_only_in_the_nn_modules():
    bad = []
    for name in MODULES:
        if name.startswith(NN_MODULES):
            continue
        for module, _, line in _imports(name):
            if module.split(".")[0] in ("torch", "torchvision", "segmentation_models_pytorch", "timm"):
                bad.append(f"{name}:{line} imports {module}")
    assert bad == []


def test_inference_never_imports_training():
    """The pipelines, their inputs and the exportable models load weights through models.checkpoint."""
    bad = []
    for name in MODULES:
        if name.startswith(("waterseg.train", "waterseg.cli", "waterseg.demo")):
            continue
        for module, _, line in _imports(name):
            if module.startswith("waterseg.train"):
                bad.append(f"{name}:{line} imports {module}")
    assert bad == []


# -- extension points: a new source and a new sink are one function / class plus one registry line --------


def test_a_toy_source_and_a_toy_sink_plug_into_run_mono(tmp_path, request):
    """A source registered for the mono pipeline (frames from a .npz file) is picked by --layout and by
    auto-detection, and a sink registered beside the built-in ones receives every processed frame, records
    its file in frames.jsonl, and its files are removed by --overwrite like the built-in outputs."""
    pytest.importorskip("torch")
    from waterseg.io import atomic_write_text
    from waterseg.run import read_frame_log, run, run_options
    from waterseg.sinks import SINKS, RunContext, Sink, register_sink
    from waterseg.sources import SOURCES, Frame, FrameRef, SourceOptions, register_source, source_names

    request.addfinalizer(lambda: SOURCES["mono"].pop("npz", None))  # registered for this test only
    request.addfinalizer(lambda: SINKS.pop("water_share", None))

    @register_source("mono", "npz", detect=lambda p: p.suffix == ".npz", describe="an .npz of frames")
    def npz_frames(path: Path, options: SourceOptions) -> Iterator[FrameRef]:
        arrays = np.load(path)
        for i, key in enumerate(sorted(arrays.files)):
            yield FrameRef(key, "", key, i, lambda key=key: Frame(arrays[key]))

    @register_sink
    class MeanSink(Sink):
        name = "water_share"
        keys = ("water_share_file",)

        def __init__(self) -> None:
            self.frames = 0

        def write(self, ctx: RunContext, ref, frame, result, rec) -> None:
            p = ctx.out / "water_share" / f"{ref.stem}.json"
            atomic_write_text(p, json.dumps({"share": float(result.water.mean())}))
            rec["water_share_file"] = str(p.relative_to(ctx.out))
            self.frames += 1

        def finish(self, ctx, records, summary) -> None:
            summary["water_share_frames"] = self.frames

    assert "npz" in source_names("mono")
    rng = np.random.default_rng(0)
    data = tmp_path / "frames.npz"
    np.savez(
        data, a=rng.integers(0, 255, (96, 128, 3), np.uint8), b=rng.integers(0, 255, (96, 128, 3), np.uint8)
    )
    out = tmp_path / "out"
    sink = MeanSink()
    summary = run(
        "mono", run_options("mono", input=str(data), video="none", overlays=False), out, sinks=[sink]
    )  # auto-detected
    assert summary["layout"] == "npz" and summary["water_share_frames"] == 2 and sink.frames == 2
    log = read_frame_log(out / "frames.jsonl")
    assert [r["id"] for r in log] == ["a", "b"]
    for r in log:
        assert (out / r["water_share_file"]).is_file() and (out / r["mask"]).is_file()
    # --overwrite removes the toy sink's files too (it knows them from the registry's keys)
    stale = out / log[1]["water_share_file"]
    np.savez(data, a=rng.integers(0, 255, (96, 128, 3), np.uint8))
    run(
        "mono",
        run_options("mono", input=str(data), video="none", overlays=False, layout="npz"),
        out,
        overwrite=True,
    )
    assert not stale.exists() and len(read_frame_log(out / "frames.jsonl")) == 1


# -- size, protocols and one definition per number ------------------------------------------------------

MAX_FILE_LINES = 500
MAX_FUNCTION_LINES = 80
#: the files and functions over the limits, each with why it is not split yet (a new one fails the test;
#: one split below the limit must leave this list, which the test checks too). Empty: keep it so.
TOO_LONG: dict[str, str] = {}


def _sizes() -> tuple[dict[str, int], dict[str, int]]:
    files, funcs = {}, {}
    for p in (SRC / "waterseg").rglob("*.py"):
        rel = p.relative_to(SRC / "waterseg").as_posix()
        text = p.read_text(encoding="utf-8")
        files[f"waterseg/{rel}"] = len(text.splitlines())
        for name, n in _functions(ast.parse(text)):
            funcs[f"{rel}:{name}"] = n
    return files, funcs


def _functions(node: ast.AST, prefix: str = "") -> Iterator[tuple[str, int]]:
    """(qualified name, lines) of every function under ``node``: ``Class.method``, ``outer.inner``, so that a
    long method cannot hide behind a short function of the same name."""
    for child in ast.iter_child_nodes(node):
        if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef):
            yield prefix + child.name, child.end_lineno - child.lineno + 1  # type: ignore[operator]
            yield from _functions(child, f"{prefix}{child.name}.")
        elif isinstance(child, ast.ClassDef):
            yield from _functions(child, f"{prefix}{child.name}.")
        else:
            yield from _functions(child, prefix)


def test_no_file_over_500_lines_and_no_function_over_80():
    files, funcs = _sizes()
    long_files = {f for f, n in files.items() if n > MAX_FILE_LINES}
    long_funcs = {f for f, n in funcs.items() if n > MAX_FUNCTION_LINES}
    assert long_files - set(TOO_LONG) == set(), "split these files (or list them with a reason)"
    assert long_funcs - set(TOO_LONG) == set(), "split these functions (or list them with a reason)"
    fixed = set(TOO_LONG) - long_files - long_funcs
    assert fixed == set(), f"no longer too long: take {sorted(fixed)} off TOO_LONG"


def test_the_protocols_are_typed_without_any():
    import typing

    from waterseg.appearance.base import MaskProposer, Segmenter
    from waterseg.pipelines import Pipeline

    protocols = [Pipeline, Segmenter, MaskProposer]
    if __import__("importlib").util.find_spec("torch") is not None:
        from waterseg.lidar.pipeline import CMNetwork

        protocols.append(CMNetwork)
    for proto in protocols:
        hints = typing.get_type_hints(proto)
        for name in dir(proto):
            member = getattr(proto, name)
            if callable(member) and not name.startswith("_"):
                hints |= {f"{name}.{k}": v for k, v in typing.get_type_hints(member).items()}
        assert hints, proto
        for where, hint in hints.items():
            assert "Any" not in repr(hint), f"{proto.__name__}.{where}: {hint!r}"


def _metric_computations(tree: ast.AST) -> list[tuple[int, str]]:
    """Lines that compute an IoU (an intersection count over a union count) or an RMS (the square root
    of a mean of squares) in place."""
    found = []

    def is_intersection(node: ast.AST) -> bool:  # np.count_nonzero(p & g), (p & g).sum()
        if isinstance(node, ast.Call) and name(node.func) in ("count_nonzero", "sum"):
            args = node.args or ([node.func.value] if isinstance(node.func, ast.Attribute) else [])
            return any(isinstance(a, ast.BinOp) and isinstance(a.op, ast.BitAnd) for a in args)
        return False

    def name(node: ast.AST) -> str:
        return node.attr if isinstance(node, ast.Attribute) else node.id if isinstance(node, ast.Name) else ""

    for node in ast.walk(tree):
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            left = (
                node.left.args[0]
                if isinstance(node.left, ast.Call) and name(node.left.func) == "float" and node.left.args
                else node.left
            )
            if is_intersection(left):
                found.append((node.lineno, "IoU"))
        if isinstance(node, ast.Call) and name(node.func) == "sqrt" and node.args:
            inner = node.args[0]
            inner = (
                inner.args[0]
                if isinstance(inner, ast.Call) and name(inner.func) == "float" and inner.args
                else inner
            )
            if isinstance(inner, ast.Call) and name(inner.func) == "mean":
                found.append((node.lineno, "RMS"))
    return sorted(found)


#: RMS values that are not metrics (a fit's own residual, a log line), with why
NOT_METRICS = {
    "waterseg/geometry/plane.py": "the RANSAC fit's residual, which the fit reports about itself",
}


def test_iou_and_rmsd_are_computed_only_in_metrics():
    roots = [SRC / "waterseg", SRC.parent / "benchmarks"]
    bad = []
    for root in roots:
        for p in root.rglob("*.py"):
            rel = p.relative_to(SRC if root.name == "waterseg" else SRC.parent).as_posix()
            if rel.startswith("waterseg/metrics/") or rel in NOT_METRICS:
                continue
            bad += [
                f"{rel}:{line} computes {what}"
                for line, what in _metric_computations(ast.parse(p.read_text()))
            ]
    assert bad == [], "use waterseg.metrics (water_iou, binary_iou, horizon_rmsd, ...)"


def test_the_metric_finder_finds_an_iou_and_an_rms():
    code = (
        "a = np.count_nonzero(p & g) / u\nb = float(np.sqrt(np.mean(x ** 2)))\nc = math.sqrt(sq.mean())\n"
        "d = (p & g).sum() / n\ne = len(keys & known) / len(known)\n"
    )
    assert [w for _, w in _metric_computations(ast.parse(code))] == ["IoU", "RMS", "RMS", "IoU"]
