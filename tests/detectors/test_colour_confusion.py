"""The measured colour confusion and the confidence it gives a camera colour label."""

from __future__ import annotations

import json

import pytest

from detectors.colour_confusion import ColourConfusion
from detectors.errors import DatasetError

PALETTE = ("black", "grey", "white")


def test_confidence_is_the_dirichlet_posterior_of_the_label():
    """Counts: grey read black 7 times, grey 3; black read black 9, grey 1. With one
    pseudo-count per true colour (C = 3): P(black | "black") = (9 + 1) / (16 + 3),
    P(grey | "grey") = (3 + 1) / (4 + 3); an unseen label gets 1/C."""
    pairs = [("grey", "black")] * 7 + [("grey", "grey")] * 3 + [("black", "black")] * 9 + [
        ("black", "grey")]
    c = ColourConfusion.from_pairs(pairs, PALETTE)
    assert c.confidence("black") == pytest.approx(10 / 19)
    assert c.confidence("grey") == pytest.approx(4 / 7)
    assert c.confidence("white") == pytest.approx(1 / 3)
    assert c.confidence("purple") == pytest.approx(1 / 3)
    assert c.total() == 20


def test_a_perfect_camera_tends_to_confidence_one():
    c = ColourConfusion.from_pairs([("black", "black")] * 10_000, PALETTE)
    assert c.confidence("black") == pytest.approx(1.0, abs=1e-3)


def test_round_trip_and_bad_files(tmp_path):
    c = ColourConfusion.from_pairs([("grey", "black"), ("black", "black")], PALETTE, "test")
    path = c.save(tmp_path / "c.json")
    assert ColourConfusion.load(path) == c
    (tmp_path / "bad.json").write_text(json.dumps({"palette": ["black"]}))
    with pytest.raises(DatasetError, match="unreadable"):
        ColourConfusion.load(tmp_path / "bad.json")
    with pytest.raises(DatasetError, match="unreadable"):
        ColourConfusion.load(tmp_path / "missing.json")
    with pytest.raises(DatasetError, match="not in the palette"):
        ColourConfusion(PALETTE, {"grey": {"mauve": 1}})
    with pytest.raises(DatasetError, match="integer"):
        ColourConfusion(PALETTE, {"grey": {"black": -1}})
