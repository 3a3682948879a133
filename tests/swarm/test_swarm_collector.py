"""The study's runs pass the garbage collector less often and put its thresholds back; a bad
threshold is refused by name."""

import gc

import pytest

import testbed.swarm.study as study
from testbed.errors import ConfigError
from testbed.swarm.collector import YOUNG_THRESHOLD, rare_collections


def test_thresholds_are_raised_inside_and_put_back_after_an_error():
    before = gc.get_threshold()
    with pytest.raises(RuntimeError), rare_collections(12_345):
        assert gc.get_threshold() == (12_345, *before[1:])
        raise RuntimeError("inside")
    assert gc.get_threshold() == before


@pytest.mark.parametrize("bad", [0, -5, 2.5, True, "700"])
def test_a_bad_threshold_is_refused_by_name(bad):
    with pytest.raises(ConfigError, match="young"), rare_collections(bad):
        pass


def test_a_method_run_happens_under_the_raised_threshold(monkeypatch):
    seen = []
    run = study.MethodSim.run

    def spy(self):
        seen.append(gc.get_threshold()[0])
        return run(self)

    monkeypatch.setattr(study.MethodSim, "run", spy)
    before = gc.get_threshold()
    cfg = study.StudyConfig(uavs=12, max_speed=20.0, duration_s=0.2, warmup_s=0.1, drain_s=0.1,
                            methods=("broadcast", "dpi"))
    study.run_study(cfg, 0, 0)
    assert seen == [YOUNG_THRESHOLD, YOUNG_THRESHOLD] and gc.get_threshold() == before
