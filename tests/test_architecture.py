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
    from waterseg.runner import read_frame_log, run_mono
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
    summary = run_mono(data, out, video="none", overlays=False, sinks=[sink])  # auto-detected
    assert summary["layout"] == "npz" and summary["water_share_frames"] == 2 and sink.frames == 2
    log = read_frame_log(out / "frames.jsonl")
    assert [r["id"] for r in log] == ["a", "b"]
    for r in log:
        assert (out / r["water_share_file"]).is_file() and (out / r["mask"]).is_file()
    # --overwrite removes the toy sink's files too (it knows them from the registry's keys)
    stale = out / log[1]["water_share_file"]
    np.savez(data, a=rng.integers(0, 255, (96, 128, 3), np.uint8))
    run_mono(data, out, video="none", overlays=False, overwrite=True, layout="npz")
    assert not stale.exists() and len(read_frame_log(out / "frames.jsonl")) == 1
