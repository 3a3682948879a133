"""``dpi-testbed detector``: render data, train, fit the range model, evaluate the UAV detector.

- ``render --out DIR --frames N --seed S``: a dataset folder (``images/`` + COCO ``labels.json``).
- ``train --out DIR [--seed] [--epochs] [--resume]``: ``checkpoint.pt`` each epoch, ``history.csv``,
  ``curves.png``, ``weights.pt``, ``train_summary.json``.
- ``fit-range --out DIR [--weights]``: validation-split detector boxes → ``range_model.json``.
- ``train-range --out DIR [--weights] [--data] [--seed] [--epochs]``: the learned range head
  (:mod:`detectors.range_train`) → ``range_head.pt``, ``range_history.csv``,
  ``range_train_summary.json``.
- ``train-wing --out DIR [--weights] [--data] [--seed] [--epochs] [--threads] [--classes-only]
  [--hard-repeat]``: the second stage (wing type, background, box refinement;
  :mod:`detectors.wing_train`) → ``wing_head.pt``, ``wing_history.csv``,
  ``wing_train_summary.json``.
- ``eval --out DIR [--weights] [--wing PATH ...] [--frames] [--seed]``: a fresh held-out set
  (seed never used in training) → ``DIR/detector_eval.json`` and ``DIR/recall_vs_range.png``.
  With ``--images DIR --labels PATH [--format yolo|coco] [--resize WxH] [--iou T ...]
  [--sequences FILE]``: that labelled set instead, class-agnostic, per sequence and pooled with
  a sequence-bootstrap CI (:mod:`detectors.labelled_eval`) → ``DIR/detector_eval_real.json``,
  ``DIR/precision_recall_real.png``, ``DIR/frames_real.png``.

Model files given on the command line are read before any frame is rendered, so a wrong file
fails at once with one line.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from testbed.commands.common import OutputFolder, out_option
from testbed.commands.inputs import check_range_model, check_weights, check_wing

detector_app = typer.Typer(
    help="The YOLO-style UAV detector: render data, train, evaluate.", no_args_is_help=True
)

Weights = Annotated[Path | None, typer.Option(
    help="Detector weights file (default: the shipped weights).")]
Data = Annotated[Path | None, typer.Option(
    help="Dataset cache folder (default DIR/data); the detector's train/val splits are reused "
         "when present.", file_okay=False)]
Epochs = Annotated[int | None, typer.Option(min=1, help="Epochs (default: the recipe's).")]
TrainFrames = Annotated[int, typer.Option(min=1, help="Training frames (seed 101).")]
HeadValFrames = Annotated[int, typer.Option(min=50, help="Validation frames (seed 202).")]
HeadSeed = Annotated[int, typer.Option(help="Seed of the initial weights, jitter and batches.")]


@detector_app.command("render")
def render(
    out: Annotated[Path, out_option("Dataset folder to write.")],
    frames: Annotated[int, typer.Option(min=1, help="Number of frames.")] = 200,
    seed: Annotated[int, typer.Option(
        help="Generator seed (frame i uses default_rng((seed, i))).")] = 0,
) -> None:
    """Render a synthetic dataset (images/ + COCO labels.json)."""
    from detectors.dataset import write_dataset

    with OutputFolder(out):
        write_dataset(out, frames, seed)


@detector_app.command("train")
def train_cmd(
    out: Annotated[Path, out_option("Run folder (checkpoint, logs, weights, data).")],
    seed: Annotated[int, typer.Option(help="Seed of the initial weights and of the crops.")] = 0,
    epochs: Annotated[int | None, typer.Option(
        min=1, help="Epochs (default: the recipe's, 22).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from DIR/checkpoint.pt.")] = False,
    train_frames: TrainFrames = 8000,
    val_frames: Annotated[int, typer.Option(min=1, help="Validation frames (seed 202).")] = 300,
    data: Data = None,
) -> None:
    """Train the detector on rendered frames (seeded, resumable, logged)."""
    from detectors.yolo.train import TrainConfig, train

    cfg = TrainConfig(train_frames=train_frames, val_frames=val_frames,
                      **({} if epochs is None else {"epochs": epochs}))
    with OutputFolder(out):
        train(out, cfg, seed=seed, resume=resume, data_dir=data)


@detector_app.command("fit-range")
def fit_range(
    out: Annotated[Path, out_option("Folder for range_model.json (and the validation data).")],
    weights: Weights = None,
    frames: Annotated[int, typer.Option(min=50, help="Validation frames (seed 202).")] = 600,
) -> None:
    """Fit the range-from-box constants on detector boxes of the validation split."""
    from detectors.runs import fit_range_on_split

    check_weights(weights)
    with OutputFolder(out):
        model, _ = fit_range_on_split(out, weights, frames)
        typer.echo(f"c={model.c} b={model.b} sigma_ln={model.sigma_ln}")


@detector_app.command("train-range")
def train_range(
    out: Annotated[Path, out_option("Run folder (range_head.pt, history, summary).")],
    weights: Weights = None,
    data: Data = None,
    seed: HeadSeed = 0,
    epochs: Epochs = None,
    train_frames: TrainFrames = 8000,
    val_frames: HeadValFrames = 600,
) -> None:
    """Train the learned range head on crops of training-split truth boxes (detector-like
    jitter measured on the validation split)."""
    import dataclasses

    import torch

    from detectors.range_train import RangeTrainConfig, train_range_on_splits

    check_weights(weights)
    torch.set_num_threads(1)  # the recipe's reproducibility holds for one thread
    cfg = RangeTrainConfig()
    if epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=epochs)
    with OutputFolder(out):
        head, _ = train_range_on_splits(out, weights, data, seed, cfg, train_frames, val_frames)
        v = head.info["val_after_sigma_scale"]
        typer.echo(
            f"validation (detector boxes): median |ln r̂/r| 3-20 m "
            f"{v['val_med_abs_ln_3_20m']:.4f}, within 1σ {v['val_within_1sigma']:.3f}, "
            f"2σ {v['val_within_2sigma']:.3f}")


@detector_app.command("train-wing")
def train_wing(
    out: Annotated[Path, out_option("Run folder (wing_head.pt, history, summary).")],
    weights: Weights = None,
    data: Data = None,
    seed: HeadSeed = 0,
    epochs: Epochs = None,
    train_frames: TrainFrames = 8000,
    val_frames: HeadValFrames = 600,
    threads: Annotated[int, typer.Option(
        min=1, max=64, help="Torch threads (the same seed and thread count give the same "
        "weights).")] = 1,
    classes_only: Annotated[bool, typer.Option(
        help="Train a classifier of the airframe classes only (the recipe of the earlier "
             "wing_classifier.pt: 48 epochs, no repeats).")] = False,
    hard_repeat: Annotated[int | None, typer.Option(
        min=1, help="Draws per epoch of each target that is truncated or < 95 % visible "
        "(default: the recipe's).")] = None,
) -> None:
    """Train the second stage (wing type, background, box refinement) on rectified crops of
    training-split truth boxes (detector-like jitter measured on the validation split), the
    distractor bodies and the detector's false alarms."""
    import dataclasses

    import torch

    from detectors.wing_train import WingTrainConfig, train_wing_on_splits

    check_weights(weights)
    torch.set_num_threads(threads)
    cfg = WingTrainConfig.classes_only() if classes_only else WingTrainConfig()
    if epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=epochs)
    if hard_repeat is not None:
        cfg = dataclasses.replace(cfg, hard_repeat=hard_repeat)
    with OutputFolder(out):
        head, _ = train_wing_on_splits(out, weights, data, seed, cfg, train_frames, val_frames)
        v = head.info["val"]
        rej = v.get("val_background_rejected")
        typer.echo(f"validation (detector boxes): wing-type accuracy {v['val_accuracy']:.4f} "
                   f"(the detector's own {v['val_accuracy_detector']:.4f}), background "
                   f"rejected {'-' if rej is None else f'{rej:.3f}'}, median IoU "
                   f"{v['val_iou_median_detector']:.3f} → {v['val_iou_median_refined']:.3f}")


@detector_app.command("eval")
def eval_cmd(
    out: Annotated[Path, out_option(
        "Folder for detector_eval.json (detector_eval_real.json with --images) and the plots.")],
    weights: Weights = None,
    frames: Annotated[int, typer.Option(min=1, help="Held-out frames to render.")] = 1000,
    seed: Annotated[int, typer.Option(
        help="Held-out generator seed (never used in training); with --images the seed of the "
             "sequence bootstrap.")] = 909,
    range_model: Annotated[Path | None, typer.Option(
        help="range_model.json (default: the shipped one).")] = None,
    calibration_seed: Annotated[int, typer.Option(
        help="Seed of the per-frame calibration errors.")] = 7,
    wing: Annotated[list[Path] | None, typer.Option(
        help="Second-stage head file; repeat for an ensemble (default: the shipped second "
             "stage). Reported under 'wing_head'.")] = None,
    images: Annotated[Path | None, typer.Option(
        help="Evaluate this labelled image folder instead of rendering (needs --labels).",
        rich_help_panel="Labelled set")] = None,
    labels: Annotated[Path | None, typer.Option(
        help="Labels of --images: a folder of YOLO NAME.txt files or a COCO JSON file.",
        rich_help_panel="Labelled set")] = None,
    label_format: Annotated[str | None, typer.Option(
        "--format", help="yolo or coco (default: yolo for a folder, coco for a file).",
        rich_help_panel="Labelled set")] = None,
    resize: Annotated[str | None, typer.Option(
        help="Stretch every image to WIDTHxHEIGHT px first (e.g. 640x480 undoes a 416x416 "
             "export); labels follow.", rich_help_panel="Labelled set")] = None,
    iou: Annotated[list[float] | None, typer.Option(
        help="IoU threshold of AP and recall; repeat for several (default: 0.5 and 0.3).",
        rich_help_panel="Labelled set")] = None,
    sequences: Annotated[Path | None, typer.Option(
        dir_okay=False, help="CSV (sequence,first,last) or JSON naming each image's sequence, "
        "the bootstrap's unit (default: every image its own unit).",
        rich_help_panel="Labelled set")] = None,
    replicates: Annotated[int, typer.Option(
        min=1, help="Bootstrap replicates of the 90 % CI.", rich_help_panel="Labelled set")
    ] = 2000,
    camera_fov: Annotated[float | None, typer.Option(
        help="Diagonal field of view (deg) assumed for the second stage's crops (default: the "
             "project camera's).", rich_help_panel="Labelled set")] = None,
    camera_pitch: Annotated[float, typer.Option(
        help="Camera elevation (deg, up positive) assumed for the second stage's crops.",
        rich_help_panel="Labelled set")] = 0.0,
) -> None:
    """Evaluate on a fresh held-out set (AP, recall per distance bin, wing type, VD errors), or
    with --images/--labels on that labelled set (class-agnostic AP at each --iou, recall and
    false alarms at the operating score, centre-hit recall of targets under 32 px)."""
    check_weights(weights)
    check_wing(wing)
    wing_arg = list(wing) if wing else "auto"
    if images is not None or labels is not None:
        _eval_labelled(out, weights, wing_arg, images, labels, label_format, resize, iou,
                       sequences, replicates, seed, camera_fov, camera_pitch)
        return
    from detectors.runs import evaluate_on_heldout

    check_range_model(range_model)
    with OutputFolder(out):
        evaluate_on_heldout(out, weights, frames, seed, range_model, calibration_seed,
                            wing=wing_arg)


def _eval_labelled(out: Path, weights: Path | None, wing, images: Path | None,
                   labels: Path | None, label_format: str | None, resize: str | None,
                   iou: list[float] | None, sequences: Path | None, replicates: int, seed: int,
                   camera_fov: float | None, camera_pitch: float) -> None:
    """``detector eval --images --labels``: read and check the set, then evaluate it."""
    from detectors.labelled_eval import DEFAULT_IOUS, evaluate_labelled_set
    from detectors.labelled_set import LabelledSet, load_sequences, parse_size
    from testbed.errors import ConfigError

    if images is None or labels is None:
        raise ConfigError("--images and --labels: give both (a labelled set) or neither "
                          "(a rendered held-out set)")
    ds = LabelledSet(images, labels, label_format, parse_size(resize) if resize else None,
                     camera_fov, camera_pitch)
    names = load_sequences(sequences, ds.stems) if sequences is not None else None
    with OutputFolder(out):
        evaluate_labelled_set(out, ds, weights, wing, tuple(iou) if iou else DEFAULT_IOUS,
                              names, replicates, seed)
