"""Build a labelled patch dataset for the classifier from labelled scenes or PNG folders.

SCENE is a folder with events.npy and labels.npy (as written by ``aemot simulate``), an
event file with ``--labels``, or a real recording's event file with ``--gt DIR`` (its
hand-made ground truth, e.g. ``benchmarks/real/<recording>``; events are labelled by it). The
tracker runs on it and every 28x28 patch it sends for validation is labelled positive when the
track's recent events come from one object, negative when they are background, and dropped when
ambiguous. With ``--from-png FOLDER`` the dataset is built from hand-labelled images instead
(FOLDER/true/*.png, FOLDER/false/*.png).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from aemot_core.cli.common import build_config, config_options
from aemot_core.cli.options import (
    output_option,
    pop_reader_kwargs,
    progress_bar,
    progress_option,
    reader_options,
    verbose_option,
)


@click.command(name="patches")
@click.argument("scenes", nargs=-1, type=click.Path(exists=True, path_type=Path))
@output_option("Dataset file to write (.npz).")
@click.option("--from-png", "png_dirs", multiple=True,
              type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Folder of labelled 28x28 PNGs (true/, false/); repeatable.")
@click.option("--labels", "labels_path", type=click.Path(exists=True, path_type=Path),
              help="Per-event labels (.npy) when SCENE is a single event file.")
@click.option("--gt", "gt_dir", type=click.Path(exists=True, file_okay=False, path_type=Path),
              help="Ground-truth folder (gt.csv, dontcare.csv, meta.json) of a real recording "
                   "when SCENE is its event file: events are labelled by it.")
@click.option("--png-patch-version", type=click.IntRange(1, 2), default=1, show_default=True,
              help="Patch geometry of --from-png images (1 = sensor frame, 2 = track frame).")
@click.option("--thin-after", type=click.IntRange(min=0), default=None,
              help="Keep every request of a track up to this request number, then every 8th "
                   "[default: keep all].")
@config_options
@click.option("--verdicts", type=click.Choice(["oracle", "model", "accept", "none"]),
              default="oracle", show_default=True,
              help="Verdicts fed back to the tracker while collecting: labels (oracle), a "
                   "model (--model), accept all, or none.")
@click.option("--model", "model_path", type=click.Path(exists=True, dir_okay=False,
              path_type=Path), help="ONNX classifier file for --verdicts model (default: the "
                                    "shipped model).")
@click.option("--pos-purity", default=0.7, show_default=True, type=click.FloatRange(0, 1),
              help="Minimum fraction of window events from one object for a positive.")
@click.option("--neg-purity", default=0.7, show_default=True, type=click.FloatRange(0, 1),
              help="Minimum fraction of background events for a negative.")
@click.option("--min-events", default=10, show_default=True, type=click.IntRange(min=1),
              help="Minimum labelled events in the window (fewer: dropped).")
@click.option("--max-events", type=click.IntRange(min=1), default=None,
              help="Stop each scene after N events.")
@click.option("--verdict-delay-events", default=1000, show_default=True,
              type=click.IntRange(min=1),
              help="Requests are answered this many events later (block size).")
@click.option("--png-out", type=click.Path(file_okay=False, path_type=Path),
              help="Also export the dataset as PNGs (true/, false/) for inspection.")
@reader_options(what="a SCENE event file")
@progress_option
@verbose_option
def command(scenes: tuple[Path, ...], output: str, png_dirs: tuple[Path, ...],
            labels_path: Path | None, gt_dir: Path | None, png_patch_version: int,
            thin_after: int | None, config_path: str | None, preset: str,
            set_: tuple[str, ...], verdicts: str, model_path: Path | None, pos_purity: float,
            neg_purity: float, min_events: int, max_events: int | None,
            verdict_delay_events: int, png_out: Path | None, progress: bool | None,
            **reader: Any) -> None:
    """Build a labelled patch dataset for the classifier from labelled scenes or PNG folders."""
    from aemot_core.classifier.dataset import (
        LabelRule,
        PatchDataset,
        dataset_from_png_folder,
        export_png_folder,
        save_dataset,
    )
    from aemot_core.errors import AemotError

    if not scenes and not png_dirs:
        raise click.UsageError("give at least one SCENE or --from-png FOLDER")
    if labels_path is not None and len(scenes) != 1:
        raise click.UsageError("--labels goes with exactly one SCENE event file")
    if gt_dir is not None and (len(scenes) != 1 or labels_path is not None):
        raise click.UsageError("--gt goes with exactly one SCENE event file and no --labels")
    read = pop_reader_kwargs(reader)
    width, height = read.pop("width"), read.pop("height")
    try:
        parts = []
        if scenes:
            from aemot_core.classifier.collect import (
                collect_patches,
                load_labelled_scene,
                load_real_scene,
            )

            cfg = build_config(config_path, preset, set_)
            classifier = None
            if verdicts == "model":
                from aemot_core.classifier.model import PatchClassifier

                classifier = PatchClassifier(model_path,
                                             patch_frame=cfg.validation.patch_frame)
            rule = LabelRule(pos_purity=pos_purity, neg_purity=neg_purity, min_events=min_events)
            for scene_path in scenes:
                scene = (load_real_scene(gt_dir, scene_path) if gt_dir is not None else
                         load_labelled_scene(scene_path, labels_path, width, height, **read))
                total = scene.events.shape[0] if max_events is None else \
                    min(max_events, scene.events.shape[0])
                with progress_bar(progress, total, f"collecting {scene_path.name}") as bar:
                    ds, st = collect_patches(
                        scene, cfg, verdicts=verdicts, classifier=classifier, rule=rule,
                        verdict_delay_events=verdict_delay_events, max_events=max_events,
                        on_block=bar.update, thin_after=thin_after,
                    )
                click.echo(f"{scene_path}: {st['events']} events, {st['requests']} requests -> "
                           f"{st['positive']} positive, {st['negative']} negative, "
                           f"{st['discarded']} discarded")
                parts.append(ds)
        for folder in png_dirs:
            ds = dataset_from_png_folder(folder, patch_version=png_patch_version)
            click.echo(f"{folder}: {ds.summary()}")
            parts.append(ds)
        ds = PatchDataset.concat(parts)
        path = save_dataset(ds, output)
        if png_out is not None:
            export_png_folder(ds, png_out)
    except AemotError as e:
        raise click.ClickException(str(e)) from e
    click.echo(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB): {ds.summary()}")
    if png_out is not None:
        click.echo(f"wrote {len(ds)} PNGs under {png_out}")
