"""``dpi-testbed detector``: render data, train, fit the range model, evaluate the UAV detector.

- ``render --out DIR --frames N --seed S``: a dataset folder (``images/`` + COCO ``labels.json``).
- ``train --out DIR [--seed] [--epochs] [--resume]``: ``checkpoint.pt`` each epoch, ``history.csv``,
  ``curves.png``, ``weights.pt``, ``train_summary.json``.
- ``fit-range --out DIR [--weights]``: validation-split detector boxes → ``range_model.json``.
- ``train-range --out DIR [--weights] [--data] [--seed] [--epochs]``: the learned range head
  (:mod:`detectors.range_train`) → ``range_head.pt``, ``range_history.csv``,
  ``range_train_summary.json``.
- ``train-wing --out DIR [--weights] [--data] [--seed] [--epochs] [--threads] [--classes-only]
  [--hard-repeat]``:
  the second stage (wing type, background, box refinement; :mod:`detectors.wing_train`) →
  ``wing_head.pt``, ``wing_history.csv``, ``wing_train_summary.json``.
- ``eval --out DIR [--weights] [--wing PATH ...] [--frames] [--seed]``: a fresh held-out set
  (seed never used in training) → ``DIR/detector_eval.json`` and ``DIR/recall_vs_range.png``.
"""

from __future__ import annotations

from pathlib import Path

import typer

from testbed.cli import app

detector_app = typer.Typer(
    help="The YOLO-style UAV detector: render data, train, evaluate.", no_args_is_help=True
)
app.add_typer(detector_app, name="detector")


@detector_app.command("render")
def render(
    out: Path = typer.Option(..., help="Dataset folder to write."),
    frames: int = typer.Option(200, min=1, help="Number of frames."),
    seed: int = typer.Option(0, help="Generator seed (frame i uses default_rng([seed, i]))."),
) -> None:
    """Render a synthetic dataset (images/ + COCO labels.json)."""
    from detectors.dataset import write_dataset

    path = write_dataset(out, frames, seed)
    typer.echo(f"wrote {frames} frames and {path}")


@detector_app.command("train")
def train_cmd(
    out: Path = typer.Option(..., help="Run folder (checkpoint, logs, weights, data)."),
    seed: int = typer.Option(0, help="Seed of the initial weights and of the crops."),
    epochs: int = typer.Option(None, min=1, help="Epochs (default: the recipe's, 22)."),
    resume: bool = typer.Option(False, help="Continue from DIR/checkpoint.pt."),
    train_frames: int = typer.Option(8000, min=1, help="Training frames (seed 101)."),
    val_frames: int = typer.Option(300, min=1, help="Validation frames (seed 202)."),
    data: Path = typer.Option(None, help="Dataset cache folder (default DIR/data)."),
) -> None:
    """Train the detector on rendered frames (seeded, resumable, logged)."""
    from detectors.yolo.train import TrainConfig, train

    cfg = TrainConfig(train_frames=train_frames, val_frames=val_frames,
                      **({} if epochs is None else {"epochs": epochs}))
    weights = train(out, cfg, seed=seed, resume=resume, data_dir=data)
    typer.echo(f"wrote {weights}")


@detector_app.command("fit-range")
def fit_range(
    out: Path = typer.Option(..., help="Folder for range_model.json (and the validation data)."),
    weights: Path = typer.Option(None, help="Weights file (default: the shipped weights)."),
    frames: int = typer.Option(600, min=50, help="Validation frames (seed 202)."),
) -> None:
    """Fit the range-from-box constants on detector boxes of the validation split."""
    from detectors.runs import fit_range_on_split

    model, path = fit_range_on_split(out, weights, frames)
    typer.echo(f"c={model.c} b={model.b} sigma_ln={model.sigma_ln}; wrote {path}")


@detector_app.command("train-range")
def train_range(
    out: Path = typer.Option(..., help="Run folder (range_head.pt, history, summary)."),
    weights: Path = typer.Option(None, help="Detector weights whose box noise is measured "
                                 "(default: the shipped weights)."),
    data: Path = typer.Option(None, help="Dataset cache folder (default DIR/data); the "
                              "detector's train/ val splits are reused when present."),
    seed: int = typer.Option(0, help="Seed of the initial weights, jitter and batches."),
    epochs: int = typer.Option(None, min=1, help="Epochs (default: the recipe's)."),
    train_frames: int = typer.Option(8000, min=1, help="Training frames (seed 101)."),
    val_frames: int = typer.Option(600, min=50, help="Validation frames (seed 202)."),
) -> None:
    """Train the learned range head on crops of training-split truth boxes (detector-like
    jitter measured on the validation split)."""
    import dataclasses

    import torch

    from detectors.range_train import RangeTrainConfig, train_range_on_splits

    torch.set_num_threads(1)  # the recipe's reproducibility holds for one thread
    cfg = RangeTrainConfig()
    if epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=epochs)
    head, path = train_range_on_splits(out, weights, data, seed, cfg, train_frames, val_frames)
    v = head.info["val_after_sigma_scale"]
    typer.echo(
        f"validation (detector boxes): median |ln r̂/r| 3-20 m {v['val_med_abs_ln_3_20m']:.4f}, "
        f"within 1σ {v['val_within_1sigma']:.3f}, 2σ {v['val_within_2sigma']:.3f}; wrote {path}"
    )


@detector_app.command("train-wing")
def train_wing(
    out: Path = typer.Option(..., help="Run folder (wing_head.pt, history, summary)."),
    weights: Path = typer.Option(None, help="Detector weights whose boxes are measured "
                                 "(default: the shipped weights)."),
    data: Path = typer.Option(None, help="Dataset cache folder (default DIR/data); the "
                              "detector's train/ val splits are reused when present."),
    seed: int = typer.Option(0, help="Seed of the initial weights, jitter and batches."),
    epochs: int = typer.Option(None, min=1, help="Epochs (default: the recipe's)."),
    train_frames: int = typer.Option(8000, min=1, help="Training frames (seed 101)."),
    val_frames: int = typer.Option(600, min=50, help="Validation frames (seed 202)."),
    threads: int = typer.Option(1, min=1, max=64, help="Torch threads (the same seed and "
                                "thread count give the same weights)."),
    classes_only: bool = typer.Option(False, "--classes-only", help="Train a classifier of "
                                      "the airframe classes only (the recipe of the earlier "
                                      "wing_classifier.pt: 48 epochs, no repeats)."),
    hard_repeat: int = typer.Option(None, min=1, help="Draws per epoch of each target that is "
                                    "truncated or < 95 % visible (default: the recipe's)."),
) -> None:
    """Train the second stage (wing type, background, box refinement) on rectified crops of
    training-split truth boxes (detector-like jitter measured on the validation split), the
    distractor bodies and the detector's false alarms."""
    import dataclasses

    import torch

    from detectors.wing_train import WingTrainConfig, train_wing_on_splits

    torch.set_num_threads(threads)
    cfg = WingTrainConfig.classes_only() if classes_only else WingTrainConfig()
    if epochs is not None:
        cfg = dataclasses.replace(cfg, epochs=epochs)
    if hard_repeat is not None:
        cfg = dataclasses.replace(cfg, hard_repeat=hard_repeat)
    head, path = train_wing_on_splits(out, weights, data, seed, cfg, train_frames, val_frames)
    v = head.info["val"]
    rej = v.get("val_background_rejected")
    typer.echo(f"validation (detector boxes): wing-type accuracy {v['val_accuracy']:.4f} "
               f"(the detector's own {v['val_accuracy_detector']:.4f}), background rejected "
               f"{'-' if rej is None else f'{rej:.3f}'}, median IoU "
               f"{v['val_iou_median_detector']:.3f} → {v['val_iou_median_refined']:.3f}; "
               f"wrote {path}")


@detector_app.command("eval")
def eval_cmd(
    out: Path = typer.Option(..., help="Folder for detector_eval.json and the plot."),
    weights: Path = typer.Option(None, help="Weights file (default: the shipped weights)."),
    frames: int = typer.Option(1000, min=1, help="Held-out frames to render."),
    seed: int = typer.Option(909, help="Held-out generator seed (never used in training)."),
    range_model: Path = typer.Option(None, help="range_model.json (default: the shipped one)."),
    calibration_seed: int = typer.Option(7, help="Seed of the per-frame calibration errors."),
    wing: list[Path] = typer.Option(None, help="Second-stage head file; repeat for an "
                                    "ensemble (default: the shipped second stage). Reported "
                                    "under 'wing_head'."),
) -> None:
    """Evaluate on a fresh held-out set: AP, recall per distance bin, wing type, VD errors."""
    from detectors.runs import evaluate_on_heldout

    path = evaluate_on_heldout(out, weights, frames, seed, range_model, calibration_seed,
                               wing=list(wing) if wing else "auto")
    typer.echo(f"wrote {path}")
