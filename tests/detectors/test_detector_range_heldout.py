"""The shipped range head on frames rendered here (never seen in training), against the box-size
model; σ calibration; seeded training is reproducible.

The rendered set: TEST_FRAMES frames from seed 5151 (not a training 101, validation 202,
evaluation 909 or weights-test 4242 seed) with targets at 3–20 m only (the range the floor is
stated for), clean targets (visible ≥ 0.95, box not at the frame edge), as in
:func:`detectors.evaluate.vd_errors`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats

from detectors.dataset import DetectionDataset, write_dataset
from detectors.evaluate import evaluate
from detectors.range_head import HeadConfig
from detectors.range_train import (
    BoxNoise,
    RangeTrainConfig,
    build_crop_set,
    train_head,
    truth_items,
)
from detectors.synth import SynthConfig
from detectors.vd_features import RangeModel, vd_features
from detectors.yolo.infer import Detection, UavDetector

pytestmark = pytest.mark.slow

TEST_SEED = 5151
TEST_FRAMES = 200
MIN_N = 40  # clean 3–20 m targets needed per box type (≈ 0.68 per frame are clean)

# Held-out (seed 909, 800 frames, 3–20 m, clean; MODEL_CARD.md "Learned range head") medians of
# |relative range error|, and the bootstrap SD of the medians and of their difference for a
# sample of N_SD targets drawn from those held-out targets:
HELDOUT = {
    "truth": {"learned": 0.0202, "box": 0.0780, "sd_learned": 0.0045, "sd_diff": 0.0135},
    "detector": {"learned": 0.0248, "box": 0.0859, "sd_learned": 0.0052, "sd_diff": 0.0157},
}
N_SD = 60
Z = 3.3  # one-sided 99.95 %: a correct model fails about once in 2000 runs per assertion


@pytest.fixture(scope="module")
def near_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("range") / "ds"
    write_dataset(folder, TEST_FRAMES, TEST_SEED, SynthConfig(range_m=(3.0, 20.0)), progress=False)
    return DetectionDataset(folder)


def _errors(ds, items, model):
    """(ln(r̂/r), σ_ln) over clean items = (image, truth, box, class)."""
    ln, sig = [], []
    frame_k, frame = -1, None
    for k, g, box, cls in items:
        ann = ds.annotations[k][g]
        if frame_k != k:
            frame_k, frame = k, ds.image(k)
        K, R, _ = ds.camera(k)
        f = vd_features(Detection(tuple(box), 1.0, cls), frame, K, R, model)
        if ann.visible_fraction < 0.95 or f.truncated or not 3 <= ann.range_m < 20:
            continue
        ln.append(np.log(f.range_m / ann.range_m))
        sig.append(f.sigma_range / f.range_m)
    return np.array(ln), np.array(sig)


@pytest.fixture(scope="module")
def truth_and_detector_items(near_set):
    truths = [
        (k, g, a.box, a.class_id)
        for k in range(len(near_set))
        for g, a in enumerate(near_set.annotations[k])
        if not a.ignore
    ]
    torch.set_num_threads(1)
    _, matches = evaluate(UavDetector.load(), near_set, progress=False)
    dets = [
        (m.image, m.truth, m.det_box, m.det_class)
        for m in matches
        if m.matched and not m.ignore
    ]
    return truths, dets


def _rel_median(ln):
    return float(np.median(np.abs(np.expm1(ln))))


def test_learned_range_beats_the_box_size_model(near_set, truth_and_detector_items):
    """Bounds from the held-out numbers (HELDOUT): the learned median must stay under the
    issue's 5 % floor and under its held-out value + Z·SD; the box-size median must exceed the
    learned one by at least the held-out difference − Z·SD of the difference (SDs for N_SD
    targets, scaled by √(N_SD/n) for this n)."""
    learned, box = RangeModel.load(), RangeModel.load().box_only()
    for name, items in (
        ("truth", truth_and_detector_items[0]),
        ("detector", truth_and_detector_items[1]),
    ):
        h = HELDOUT[name]
        ln_l, _ = _errors(near_set, items, learned)
        ln_b, _ = _errors(near_set, items, box)
        n = len(ln_l)
        assert n >= MIN_N, (name, n)
        m_l, m_b = _rel_median(ln_l), _rel_median(ln_b)
        s = np.sqrt(N_SD / n)
        assert m_l <= min(0.05, h["learned"] + Z * h["sd_learned"] * s), (name, n, m_l)
        margin = h["box"] - h["learned"] - Z * h["sd_diff"] * s
        assert margin > 0
        assert m_b - m_l >= margin, (name, n, m_l, m_b, margin)


def test_learned_sigma_is_calibrated_within_binomial_bounds(near_set, truth_and_detector_items):
    """With detector boxes (the σ was fitted to them) the share of |ln(r̂/r)| within 1σ and 2σ
    must lie inside the two-sided 99.9 % binomial interval around the normal's 0.683 / 0.954
    for this n (scipy.stats.binom)."""
    ln, sig = _errors(near_set, truth_and_detector_items[1], RangeModel.load())
    n = len(ln)
    assert n >= MIN_N
    z = np.abs(ln) / sig
    for k, p in ((1, 0.6826894921), (2, 0.9544997361)):
        lo, hi = stats.binom.ppf([0.0005, 0.9995], n, p)
        assert lo <= int((z <= k).sum()) <= hi, (k, int((z <= k).sum()), n, lo, hi)


def test_training_is_reproducible_with_a_seed(near_set):
    """Two runs with seed 3 give bit-identical weights (one torch thread); seed 4 differs."""
    torch.set_num_threads(1)
    cfg = RangeTrainConfig(
        epochs=1, batch_size=16, warmup_steps=2, head=HeadConfig(widths=(8, 8, 8, 8, 8, 8))
    )
    items = truth_items(near_set, max_frames=30)
    cs = build_crop_set(near_set, items, cfg.head, progress=False)
    rng = np.random.default_rng(0)
    noise = BoxNoise(rng.normal(0, 0.03, (40, 4)), rng.uniform(2, 5, 40), np.array([[9, 1],
                                                                                   [1, 9]]))
    spans = (1.4284, 1.7588)

    def run(seed):
        head, hist = train_head(cs, cs, noise, spans, cfg, seed=seed, progress=False)
        return head.net.state_dict(), hist, head.sigma_scale

    a, ha, ka = run(3)
    b, hb, kb = run(3)
    c, _, _ = run(4)
    assert all(torch.equal(a[n], b[n]) for n in a) and ka == kb
    assert [h["train_nll"] for h in ha] == [h["train_nll"] for h in hb]
    assert not all(torch.equal(a[n], c[n]) for n in a)
