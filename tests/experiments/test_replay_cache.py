"""The replay's trial cache resumes a run only with the same configuration and the same code."""

import dataclasses

from detectors.vd_features import CalibrationError
from testbed.experiments.replay import ReplayConfig, TrialCache, code_digest
from testbed.experiments.replay_trial import TrialOutcome


def _outcome(index: int) -> TrialOutcome:
    return TrialOutcome(index, [(index, 0.0, "vd_only", 5.0, 5.1)], [], {}, 1.0, 1.0,
                        CalibrationError(), [], {})


def test_a_cached_trial_is_loaded_by_the_same_code_only(tmp_path):
    cfg = ReplayConfig(trials=2)
    TrialCache(tmp_path, cfg, code="a").save(_outcome(0))
    assert list(TrialCache(tmp_path, cfg, code="a").load()) == [0]
    assert TrialCache(tmp_path, cfg, code="b").load() == {}  # other code: flown again
    assert TrialCache(tmp_path, dataclasses.replace(cfg, seed=1), code="a").load() == {}


def test_the_code_digest_follows_every_source_byte(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "a.py").write_text("x = 1\n")
    (pkg / "sub" / "b.py").write_text("y = 2\n")
    (pkg / "notes.txt").write_text("not code")
    d0 = code_digest((pkg,))
    code_digest.cache_clear()
    (pkg / "notes.txt").write_text("still not code")
    assert code_digest((pkg,)) == d0
    code_digest.cache_clear()
    (pkg / "sub" / "b.py").write_text("y = 3\n")
    assert code_digest((pkg,)) != d0
    code_digest.cache_clear()
    assert len(code_digest()) == 64  # the project's own packages
