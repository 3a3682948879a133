"""How far the camera's body-colour label can be trusted: a confusion table measured on renders.

The camera names a detection's colour by the nearest palette colour of its body pixels
(:func:`detectors.vd_features.vd_features`). Shading, the sky behind and the view change
that: on the crowd's renders a grey airframe reads "black" more often than "grey". A label
given with confidence 1 then makes the categorical feature floor the right pair's similarity.

:class:`ColourConfusion` holds counts ``n[true][measured]`` of detections matched to their
target on rendered frames and turns them into the confidence a measured label deserves: the
posterior ``P(true = ℓ | measured = ℓ)`` with a uniform Dirichlet prior (one pseudo-count per
true colour of the palette, so an unseen label gets ``1 / C``), which is the ``c`` of the
categorical feature's vector ``c·e_ℓ + (1 − c)/C`` (:mod:`pipeline.features`).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable, Mapping
from pathlib import Path

from detectors.errors import DatasetError
from testbed.io import atomic
from testbed.io.paths import DETECTORS_DIR

COLOUR_CONFUSION_PATH = DETECTORS_DIR / "colour_confusion.json"


@dataclasses.dataclass(frozen=True)
class ColourConfusion:
    """Counts ``counts[true][measured]`` over the palette ``palette`` (names), and where they
    were measured (``source``)."""

    palette: tuple[str, ...]
    counts: Mapping[str, Mapping[str, int]]
    source: str = ""

    def __post_init__(self):
        known = set(self.palette)
        for true, row in self.counts.items():
            for measured, n in row.items():
                if true not in known or measured not in known:
                    raise DatasetError(f"colour confusion: {true!r} → {measured!r} is not in "
                                       f"the palette {self.palette}")
                if not (isinstance(n, int) and n >= 0):
                    raise DatasetError(f"colour confusion: count {true!r} → {measured!r} must "
                                       f"be an integer >= 0, got {n!r}")

    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[str, str]], palette: Iterable[str],
                   source: str = "") -> ColourConfusion:
        """From (true, measured) label pairs."""
        counts: dict[str, dict[str, int]] = {}
        for true, measured in pairs:
            row = counts.setdefault(true, {})
            row[measured] = row.get(measured, 0) + 1
        return cls(tuple(palette), counts, source)

    def confidence(self, measured: str) -> float:
        """``P(true = measured | measured)`` under the uniform Dirichlet prior (module
        docstring); a label outside the palette gets ``1 / C``."""
        C = len(self.palette)
        if measured not in self.palette:
            return 1.0 / C
        column = [self.counts.get(t, {}).get(measured, 0) for t in self.palette]
        return (self.counts.get(measured, {}).get(measured, 0) + 1) / (sum(column) + C)

    def total(self) -> int:
        return sum(sum(row.values()) for row in self.counts.values())

    def save(self, path: str | Path = COLOUR_CONFUSION_PATH) -> Path:
        return atomic.write_json(path, {"palette": list(self.palette),
                                        "counts": {t: dict(r) for t, r in self.counts.items()},
                                        "source": self.source})

    @classmethod
    def load(cls, path: str | Path = COLOUR_CONFUSION_PATH) -> ColourConfusion:
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            return cls(tuple(d["palette"]), {str(t): {str(m): n for m, n in r.items()}
                                             for t, r in d["counts"].items()},
                       str(d.get("source", "")))
        except (OSError, KeyError, AttributeError, TypeError, json.JSONDecodeError) as exc:
            raise DatasetError(f"colour confusion {path}: unreadable ({exc})") from None
