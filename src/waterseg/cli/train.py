"""``waterseg train cm | appearance`` and ``waterseg ablate``: training commands (need the nn extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from waterseg._cm_archs import CM_ARCHITECTURES
from waterseg.cli._common import (
    CMDataOpt,
    EpochsOpt,
    HalfOpt,
    SeedOpt,
    SetOpt,
    TimeBudgetOpt,
    TrainDeviceOpt,
    TrainResumeOpt,
    WorkersOpt,
    app,
    choices,
    console,
    epoch_progress,
    err_console,
    handle_errors,
    parse_seeds,
    progress_bar,
    train_app,
)
from waterseg.config import parse_sets
from waterseg.errors import ConfigError

__all__ = ["APPEARANCE_PRESETS", "CM_ARCHS", "CM_PRESETS", "ablate", "train_appearance_cmd", "train_cm_cmd"]

# The training presets live in torch modules, which the CLI must not import to show its help (a core
# install has no torch, and importing it costs seconds): their names are listed here, and
# tests/test_cli.py checks that they equal the registries (train.TRAIN_PRESETS,
# train.appearance.APPEARANCE_PRESETS). The architectures come from their registry itself (plain data).
CM_PRESETS = ("cmws-paper", "cpu-small", "cpu-tiny")
CM_ARCHS = tuple(CM_ARCHITECTURES)
APPEARANCE_PRESETS = ("cpu", "baseline", "paper", "tiny")


@train_app.command("cm")
@handle_errors
def train_cm_cmd(
    data: CMDataOpt,
    out: Annotated[Path, typer.Option("--out", help="Output folder (checkpoints, log.jsonl).")],
    preset: Annotated[str, typer.Option("--preset", help=choices(CM_PRESETS) + ".")] = "cpu-small",
    arch: Annotated[
        str | None,
        typer.Option("--arch", help=f"{choices(CM_ARCHS)} (default: the preset's)."),
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", help="A training config YAML or JSON (e.g. the train_config.json a run wrote)."
        ),
    ] = None,
    epochs: EpochsOpt = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", min=1, help="Override the batch size.")
    ] = None,
    lr: Annotated[float | None, typer.Option("--lr", help="Override the learning rate.")] = None,
    seed: SeedOpt = None,
    device: TrainDeviceOpt = "auto",
    workers: WorkersOpt = 0,
    resume: TrainResumeOpt = False,
    time_budget: TimeBudgetOpt = None,
    export: Annotated[
        Path | None, typer.Option("--export", help="Also write the best model, weights only, here.")
    ] = None,
    half: HalfOpt = False,
    sets: SetOpt = None,
) -> None:
    """Train a CM network (or its image-only twin). Under torchrun it trains distributed (gloo / nccl)."""
    from waterseg.train import create_train_config, load_model, save_model, train

    over: dict[str, Any] = {**parse_sets(sets), "device": device, "workers": workers}
    for k, v in (
        ("epochs", epochs),
        ("batch_size", batch_size),
        ("lr", lr),
        ("seed", seed),
        ("time_budget_s", time_budget),
    ):
        if v is not None:
            over[k] = v
    from waterseg.config import load_yaml
    from waterseg.train import TrainConfig

    base = load_yaml(TrainConfig, config) if config is not None else None  # JSON is YAML too
    cfg = create_train_config(preset, arch, base, **over)
    with progress_bar("train cm", None) as bar:
        prog = epoch_progress(bar, cfg.epochs, lambda i, n, info: f"val MaxF (refined 2D) {info['MaxF']:.2f}")
        rec = train(cfg, data, out, resume=resume, progress=prog)
    _say_stopped(rec, cfg.epochs)
    if export is not None and (out / "best.pt").is_file():
        model, meta = load_model(out / "best.pt")
        save_model(
            model,
            export,
            {"train_config": {"size": list(cfg.size), "num_points": cfg.num_points}, **meta},
            half=half,
        )
        console.print(f"exported {export}")
    val = rec.get("val", {})
    if val:
        console.print("val: " + ", ".join(f"{k} MaxF {v['MaxF']:.2f}" for k, v in val.items()))
    console.print(f"checkpoints in {out}")


def _say_stopped(record: dict[str, Any], epochs: int) -> None:
    if record.get("stopped") == "time_budget":
        console.print(
            f"stopped by the time budget ({record['budget_s']:.0f} s) after epoch {record.get('epoch', -1) + 1} "
            f"of {epochs} (the longest took {record['longest_epoch_s']:.0f} s); --resume goes on"
        )


_AppDataOpt = Annotated[
    list[str],
    typer.Option(
        "--data",
        help="Labelled data as LAYOUT:PATH[@WEIGHT][?split=NAME&aspect=W:H&exclude=ID,ID&groups=equal], "
        "repeatable (layouts: oasis, mastr1325, lars, folder, sim). WEIGHT: the source's share of every "
        "batch, whatever its size.",
    ),
]
_AppOutOpt = Annotated[Path, typer.Option("--out", help="Output folder (checkpoints, log.jsonl).")]
_AppPresetOpt = Annotated[
    str, typer.Option("--preset", help=f"Training preset: {choices(APPEARANCE_PRESETS)}.")
]
_AppConfigOpt = Annotated[
    Path | None,
    typer.Option("--config", help="A training config YAML (e.g. a train_config written before)."),
]
_AppValOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--val",
        help="Validation data as LAYOUT:PATH (best.pt by its best_by score: water IoU unless --set best_by=q).",
    ),
]
_SimFramesOpt = Annotated[
    str | None,
    typer.Option("--sim-frames", help="Simulator frames rendered and mixed in: N, or N@WEIGHT (a share)."),
]
_ExportOpt = Annotated[
    Path | None, typer.Option("--export", help="Also write the final model, weights only, here.")
]
_InitOpt = Annotated[
    Path | None,
    typer.Option(
        "--init",
        help="Fine-tune: start from these appearance weights (e.g. the shipped "
        "appearance-lite0-fpn.pt, or a run's last.pt) instead of ImageNet.",
    ),
]


@train_app.command("appearance")
@handle_errors
def train_appearance_cmd(
    data: _AppDataOpt,
    out: _AppOutOpt,
    preset: _AppPresetOpt = "cpu",
    config: _AppConfigOpt = None,
    val: _AppValOpt = None,
    epochs: EpochsOpt = None,
    sim_frames: _SimFramesOpt = None,
    seed: SeedOpt = None,
    device: TrainDeviceOpt = "auto",
    workers: WorkersOpt = 0,
    resume: TrainResumeOpt = False,
    time_budget: TimeBudgetOpt = None,
    export: _ExportOpt = None,
    init: _InitOpt = None,
    half: HalfOpt = False,
    sets: SetOpt = None,
) -> None:
    """Train the obstacle / water / sky network on real photos (+ simulator frames), from the ImageNet start
    or, with --init, from weights trained before (fine-tuning on your own camera's photos)."""
    from waterseg.config import load_yaml
    from waterseg.train.appearance import (
        AppearanceTrainConfig,
        create_appearance_config,
        export_appearance,
        load_labelled,
        render_sim_frames,
        resolve_device,
        train_appearance,
    )
    from waterseg.train.mix import parse_sim_spec, parse_source

    over: dict[str, Any] = {**parse_sets(sets), "device": device, "workers": workers}
    if init is not None:
        if not init.is_file():
            raise ConfigError(f"--init {init}: no such file")
        over["init_weights"] = str(init)
    sim_weight = None
    if sim_frames is not None:
        over["sim_frames"], sim_weight = parse_sim_spec(sim_frames)
    for k, v in (("epochs", epochs), ("seed", seed), ("time_budget_s", time_budget)):
        if v is not None:
            over[k] = v
    base = load_yaml(AppearanceTrainConfig, config) if config is not None else None
    cfg = create_appearance_config(preset, base, **over)
    resolve_device(cfg.device)
    sources = [parse_source(d) for d in data]
    items = load_labelled(sources)
    val_items = load_labelled(val) if val else None
    if cfg.sim_frames:
        console.print(f"rendering {cfg.sim_frames} simulator frames")
        items = [*items, *render_sim_frames(cfg.sim_frames, (512, 384), cfg.sim_seed)]
    shares = _shares(sources, items, cfg.sim_frames, sim_weight)
    console.print(
        f"training on {len(items)} frames" + (f", validating on {len(val_items)}" if val_items else "")
    )
    with progress_bar("train appearance", None) as bar:
        prog = epoch_progress(bar, cfg.epochs, _val_note if val_items else None)
        rec = train_appearance(
            cfg,
            items,
            out,
            val_items=val_items,
            resume=resume,
            progress=prog,
            shares=shares,
            equal_groups=[src.name for src in sources if src.equal_groups],
        )
    _say_stopped(rec, cfg.epochs)
    if export is not None:
        src = out / ("best.pt" if val_items and (out / "best.pt").is_file() else "last.pt")
        export_appearance(src, export, half=half, data=data)
        console.print(f"exported {export}")
    console.print(f"checkpoints in {out}")


def _val_note(_i: int, _n: int, info: dict[str, Any]) -> str:
    """An epoch's validation scores on the progress bar."""
    return (
        f"val water IoU {info['water_iou']:.4f}, obstacle F1 "
        f"{info.get('f1', float('nan')):.1f} %, Q {info.get('q', float('nan')):.1f}"
    )


def _shares(
    sources: list[Any], items: list[Any], sim_frames: int, sim_weight: float | None
) -> dict[str, float] | None:
    """Each source's share of every batch where a weight was given (printed), else None (by size)."""
    from waterseg.train.mix import mix_weights

    if sim_weight is None and not any(src.weight is not None for src in sources):
        return None
    counts = [(src.name, src.weight, sum(it.source == src.name for it in items)) for src in sources]
    if sim_frames:
        counts.append(("sim", sim_weight, sim_frames))
    shares = mix_weights(counts)
    short = {src.name: src.layout + (f" {src.split}" if src.split else "") for src in sources}
    console.print(
        "shares of every batch: " + ", ".join(f"{short.get(n, n)} {w:.2f}" for n, w in shares.items())
    )
    return shares


@app.command()
@handle_errors
def ablate(
    table: Annotated[
        int,
        typer.Option(
            "--table", help="1: 2D networks, 2: modules, 3: image-wise fusion, 4: prediction fusion."
        ),
    ],
    data: CMDataOpt,
    out: Annotated[Path, typer.Option("--out", help="Output folder (one training run per row).")] = Path(
        "ablations"
    ),
    preset: Annotated[str, typer.Option("--preset", help="Training preset of every row.")] = "cpu-small",
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", help="A training config YAML / JSON every row starts from (instead of --preset)."
        ),
    ] = None,
    epochs: EpochsOpt = None,
    device: TrainDeviceOpt = "auto",
    seeds: Annotated[
        str | None,
        typer.Option("--seeds", help="Train every row once per seed (0,1,2) and report mean ± std."),
    ] = None,
    sets: SetOpt = None,
) -> None:
    """Run one of the CM paper's experiment grids and write its table (markdown + JSON)."""
    from waterseg.train.ablate import ablate as run_ablation

    over: dict[str, Any] = {**parse_sets(sets), "device": device}
    if epochs is not None:
        over["epochs"] = epochs
    from waterseg.config import load_yaml
    from waterseg.train import TrainConfig

    base = load_yaml(TrainConfig, config) if config is not None else None
    res = run_ablation(
        table,
        data,
        out,
        preset,
        progress=lambda s: err_console.print(s),
        seeds=parse_seeds(seeds),
        base=base,
        **over,
    )
    typer.echo(res["markdown"])
    console.print(f"wrote {out / f'table{table}'}")
