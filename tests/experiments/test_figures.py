"""``make_figures`` writes the four figures under their stable names, from real (tiny) runs."""

from __future__ import annotations

import pytest

from testbed.experiments.figures import (
    FIGURE_NAMES,
    FigureRecipe,
    FiguresError,
    make_figures,
)
from testbed.experiments.replay import ReplayConfig
from testbed.swarm.sweep import SweepSpec

PNG = b"\x89PNG\r\n\x1a\n"


def _tiny_recipe() -> FigureRecipe:
    return FigureRecipe(
        replay=ReplayConfig(trials=1, seed=3, camera_hz=5.0, workers=1, record=False),
        sweep=SweepSpec(uavs=(10,), max_speeds=(20.0,), runs=1, duration_s=1.0,
                        methods=("broadcast",)),
        workers=1)


@pytest.mark.slow
def test_make_figures_writes_the_four_pngs(tmp_path):
    work = tmp_path / "work"
    paths = make_figures(tmp_path / "figs", quick=True, progress=False, recipe=_tiny_recipe(),
                         work_dir=work)
    assert sorted(p.name for p in paths) == sorted(FIGURE_NAMES.values())
    for p in paths:
        assert p.read_bytes().startswith(PNG)
    # each figure is the byte copy of the plot its run wrote
    assert (tmp_path / "figs" / "fig5b_ranging_cdf.png").read_bytes() == (
        work / "replay" / "ranging_cdf.png").read_bytes()
    assert (tmp_path / "figs" / "fig6_rates.png").read_bytes() == (
        work / "swarm" / "rates.png").read_bytes()


@pytest.mark.slow
def test_make_figures_reuses_a_replay_folder(tmp_path):
    replay = tmp_path / "replay"
    replay.mkdir()
    cdf = PNG + b"a replay's CDF"
    (replay / "ranging_cdf.png").write_bytes(cdf)
    work = tmp_path / "work"
    make_figures(tmp_path / "figs", progress=False, replay_dir=replay, recipe=_tiny_recipe(),
                 work_dir=work)
    assert (tmp_path / "figs" / "fig5b_ranging_cdf.png").read_bytes() == cdf
    assert not (work / "replay").exists()


def test_a_replay_folder_without_its_cdf_is_refused(tmp_path):
    with pytest.raises(FiguresError, match="replay_dir"):
        make_figures(tmp_path / "figs", replay_dir=tmp_path, recipe=_tiny_recipe())
