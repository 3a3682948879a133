"""``dpi-testbed detector``: render data, train, fit the range model, evaluate the UAV detector.

- ``render --out DIR --frames N --seed S``: a dataset folder (``images/`` + COCO ``labels.json``).
- ``train --out DIR [--seed] [--epochs] [--resume]``: ``checkpoint.pt`` each epoch, ``history.csv``,
  ``curves.png``, ``weights.pt``, ``train_summary.json``. With ``--finetune IMAGES --labels PATH
  [--format] [--resize] [--sequences] [--weights] [--mix] [--val-fraction] [--lr]
  [--batch-size] [--patience]``: fine-tune on those labelled frames (:mod:`detectors.finetune`)
  → ``weights.pt``, ``training_history.csv``, ``training_curves.png``,
  ``finetune_summary.json``, ``checkpoint.pt``.
- ``fit-range --out DIR [--weights]``: validation-split detector boxes → ``range_model.json``.
- ``fit-error-process --replay RUN --out DIR [--range-model]``: the camera's range error
  process over time on a replay run's flights (:mod:`testbed.experiments.replay_error_process`)
  → ``range_model.json`` with the measured correlated fraction and correlation time,
  ``range_error_process.png``.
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


_FT = "Fine-tuning on your labelled frames (--finetune)"


@detector_app.command("train")
def train_cmd(
    out: Annotated[Path, out_option("Run folder (checkpoint, logs, weights, data).")],
    seed: Annotated[int, typer.Option(
        help="Seed of the initial weights and of the crops (with --finetune: of the "
             "validation split and the crops).")] = 0,
    epochs: Annotated[int | None, typer.Option(
        min=1, help="Epochs (default: the recipe's, 22; with --finetune 12, the most: "
                    "early stopping).")] = None,
    resume: Annotated[bool, typer.Option(help="Continue from DIR/checkpoint.pt.")] = False,
    train_frames: Annotated[int | None, typer.Option(
        min=1, help="Training frames (seed 101; default 8000).")] = None,
    val_frames: Annotated[int | None, typer.Option(
        min=1, help="Validation frames (seed 202; default 300).")] = None,
    mission_frames: Annotated[int | None, typer.Option(
        min=0, help="Also train on this many frames of the mission scenes (the two paper "
                    "airframes in their own liveries; seed 101; default 0).")] = None,
    data: Data = None,
    init_weights: Annotated[Path | None, typer.Option(
        "--init-weights", dir_okay=False,
        help="Start training on renders from these weights instead of a seeded fresh model "
             "(a warm start).")] = None,
    finetune: Annotated[Path | None, typer.Option(
        "--finetune", file_okay=False,
        help="Fine-tune the detector on this folder of your own labelled images (needs "
             "--labels) instead of training from scratch on renders.",
        rich_help_panel=_FT)] = None,
    labels: Annotated[Path | None, typer.Option(
        help="Labels of --finetune: a folder of YOLO NAME.txt files or a COCO JSON file (as "
             "for detector eval --labels; boxes without an airframe type).",
        rich_help_panel=_FT)] = None,
    label_format: Annotated[str | None, typer.Option(
        "--format", help="yolo or coco (default: yolo for a folder, coco for a file).",
        rich_help_panel=_FT)] = None,
    resize: Annotated[str | None, typer.Option(
        help="Stretch every image to WIDTHxHEIGHT px first; labels follow.",
        rich_help_panel=_FT)] = None,
    sequences: Annotated[Path | None, typer.Option(
        dir_okay=False, help="CSV (sequence,first,last) or JSON naming each image's sequence: "
        "whole sequences are held out for validation (default: a seeded split of frames).",
        rich_help_panel=_FT)] = None,
    weights: Annotated[Path | None, typer.Option(
        help="Detector weights to start from (default: the shipped weights).",
        rich_help_panel=_FT)] = None,
    val_fraction: Annotated[float | None, typer.Option(
        min=0.01, max=0.5, help="Share of your frames held out for validation (default 0.2).",
        rich_help_panel=_FT)] = None,
    mix: Annotated[float | None, typer.Option(
        min=0.0, max=0.9, help="Share of the training crops from rendered frames of our "
        "airframes, with their types (default 0.25; 0: your frames only).",
        rich_help_panel=_FT)] = None,
    lr: Annotated[float | None, typer.Option(
        min=1e-7, help="Peak learning rate (default 3e-3 on renders; with --finetune 3e-4, a "
                       "tenth of it).")] = None,
    batch_size: Annotated[int | None, typer.Option(
        min=1, help="Crops per batch (default 16).", rich_help_panel=_FT)] = None,
    patience: Annotated[int | None, typer.Option(
        min=1, help="Stop after this many epochs without a better validation AP50 "
        "(default 4).", rich_help_panel=_FT)] = None,
    threads: Annotated[int | None, typer.Option(
        min=1, max=64, help="Torch threads (default 2).", rich_help_panel=_FT)] = None,
) -> None:
    """Train the detector on rendered frames (seeded, resumable, logged), or with --finetune
    fine-tune it on your own labelled frames (validation split, best epoch exported)."""
    from testbed.errors import ConfigError

    ft_options = {"--labels": labels, "--format": label_format, "--resize": resize,
                  "--sequences": sequences, "--weights": weights, "--val-fraction": val_fraction,
                  "--mix": mix, "--batch-size": batch_size, "--patience": patience,
                  "--threads": threads}
    if finetune is None:
        for option, value in ft_options.items():
            if value is not None:
                raise ConfigError(f"{option}: only with --finetune IMAGES_DIR (fine-tuning)")
        from detectors.yolo.train import TrainConfig, train

        check_weights(init_weights, "--init-weights")
        cfg = TrainConfig(train_frames=8000 if train_frames is None else train_frames,
                          val_frames=300 if val_frames is None else val_frames,
                          mission_frames=mission_frames or 0,
                          **({} if epochs is None else {"epochs": epochs}),
                          **({} if lr is None else {"lr": lr}))
        with OutputFolder(out):
            train(out, cfg, seed=seed, resume=resume, data_dir=data, init_weights=init_weights)
        return
    for option, value in (("--train-frames", train_frames), ("--val-frames", val_frames),
                          ("--mission-frames", mission_frames),
                          ("--init-weights", init_weights)):
        if value is not None:
            raise ConfigError(f"{option}: not with --finetune (the frames are yours)")
    if labels is None:
        raise ConfigError("--finetune: give the labels of the images with --labels")
    _finetune(out, finetune, labels, label_format, resize, sequences, weights, seed, resume,
              data, {"epochs": epochs, "val_fraction": val_fraction, "mix": mix, "lr": lr,
                     "batch_size": batch_size, "patience": patience, "threads": threads})


def _finetune(out: Path, images: Path, labels: Path, label_format: str | None,
              resize: str | None, sequences: Path | None, weights: Path | None, seed: int,
              resume: bool, data: Path | None, options: dict) -> None:
    """``detector train --finetune``: check the inputs, then fine-tune
    (:func:`detectors.finetune.finetune`)."""
    from detectors.finetune import FinetuneConfig, finetune
    from detectors.labelled_set import parse_size

    check_weights(weights)
    size = parse_size(resize) if resize else None
    cfg = FinetuneConfig(**{k: v for k, v in options.items() if v is not None})
    with OutputFolder(out):
        path = finetune(out, images, labels, label_format, size, sequences, weights, cfg,
                        seed=seed, resume=resume, data_dir=data)
        typer.echo(f"fine-tuned weights: {path} (detector eval --weights {path})")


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


@detector_app.command("fit-error-process")
def fit_error_process_cmd(
    replay: Annotated[Path, typer.Option(
        help="A replay run's folder (its errors.csv and summary.json); use a seed the results "
             "are not quoted on.", file_okay=False, exists=True)],
    out: Annotated[Path, out_option("Folder for range_model.json and the plot.")],
    range_model: Annotated[Path | None, typer.Option(
        help="Range model to update (default: the shipped one).")] = None,
) -> None:
    """Measure how the camera's range error evolves over a flight (correlated share, time)."""
    from detectors.vd_features import RangeModel
    from testbed.experiments.replay_error_process import (
        ESTIMATOR_NAMES,
        fit_replay_error_process,
        plot_error_process,
    )

    check_range_model(range_model)
    base = RangeModel.load(head=None) if range_model is None else RangeModel.load(
        range_model, head=None)
    model, fits, data = fit_replay_error_process(replay, base)
    with OutputFolder(out):
        model.save(out / "range_model.json")
        plot_error_process(fits, data, out / "range_error_process.png")
    for i, p in sorted(fits.items()):
        tau = "not resolved" if p.correlation_time is None else f"{p.correlation_time:.3f} s"
        typer.echo(f"{ESTIMATOR_NAMES[i]}: rho {p.correlated_fraction:.3f} (slow tau "
                   f"{p.slow_tau:.3g} s), correlation time {tau}; fast {p.fast:.3g} "
                   f"(tau {p.fast_tau:.3g} s), white {p.white:.3g}; {p.samples} frames")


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
