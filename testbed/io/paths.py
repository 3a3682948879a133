"""Where the project's files live: the repository root, ``assets/`` and ``recordings/``."""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
ASSETS_DIR = REPO_ROOT / "assets"
AIRFRAMES_DIR = ASSETS_DIR / "airframes"
DETECTORS_DIR = ASSETS_DIR / "detectors"
CONFIGS_DIR = REPO_ROOT / "configs"
RECORDINGS_DIR = REPO_ROOT / "recordings"
REFERENCE_DIR = RECORDINGS_DIR / "reference"
