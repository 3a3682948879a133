"""Consistency statistics of the replay: χ² intervals against scipy and Monte Carlo, the effective
sample size for correlated epochs, and the stage's NEES against a hand computation."""

import numpy as np
import pytest
from scipy.stats import chi2

from pipeline.mapper import Track
from testbed.experiments.replay_consistency import ConsistencyStage, consistency_summary
from testbed.experiments.replay_epoch import Epoch
from testbed.sim.state import VehicleState


def _rows(values: np.ndarray, runs: int) -> list:
    """(trial, t, mapper, nees_p, nees_s, nis, along, across, along_z) rows: ``values`` (runs,
    epochs) as position NEES, state NEES = twice it (a 6-dof stand-in), NIS = it, along/across
    a third and two thirds of it, the signed along error √(along)."""
    return [(k, round(0.1 * j, 6), "dpi", float(v), float(2 * v), float(v), v / 3, 2 * v / 3,
             float(np.sqrt(v / 3))) for k in range(runs) for j, v in enumerate(values[k])]


def test_white_chi2_samples_are_consistent_and_the_monte_carlo_band_holds_95_percent():
    rng = np.random.default_rng(1)
    runs, epochs = 10, 300
    s = consistency_summary(_rows(rng.chisquare(3, (runs, epochs)), runs))["dpi"]["nees_position"]
    n = runs * epochs
    lo, hi = chi2.ppf([0.025, 0.975], 3 * n) / n
    assert s["interval95_independent"] == pytest.approx([lo, hi])
    assert s["consistent"] and abs(s["lag1_autocorrelation"]) < 0.1
    # per epoch the mean over 10 runs lies in its χ²_30/10 band 95 % of the time: binomial
    # sd over 300 epochs √(0.95·0.05/300) = 0.0126, 3 sd
    assert abs(s["monte_carlo"]["share_inside"] - 0.95) < 3 * 0.0126


def test_correlated_epochs_need_the_effective_sample_size():
    """AR(1) Gaussian errors (ρ = 0.9) with unit variance give NEES ~ χ²_3 at every epoch but
    highly correlated in time: the interval for independent samples rejects the consistent filter
    most of the time, the N_eff interval keeps about its 95 % coverage (checked over 40 runs)."""
    rng = np.random.default_rng(2)
    runs, epochs, rho = 10, 400, 0.9
    cover_ind = cover_eff = 0
    reps = 40
    for _ in range(reps):
        x = np.zeros((runs, epochs, 3))
        x[:, 0] = rng.normal(size=(runs, 3))
        for j in range(1, epochs):
            x[:, j] = rho * x[:, j - 1] + np.sqrt(1 - rho**2) * rng.normal(size=(runs, 3))
        s = consistency_summary(_rows((x**2).sum(-1), runs))["dpi"]["nees_position"]
        lo, hi = s["interval95_independent"]
        cover_ind += lo <= s["mean"] <= hi
        cover_eff += s["consistent"]
    # the squared AR(1) has lag-one correlation ρ² = 0.81; independent intervals are then about
    # √(1.81/0.19) ≈ 3× too narrow (coverage ≈ 0.5), the N_eff one covers ≈ 0.95
    assert cover_eff / reps >= 0.85
    assert cover_ind / reps <= 0.75


def test_stage_nees_is_the_hand_computed_quadratic_form():
    P = np.diag([0.04, 0.09, 0.25, 1.0, 1.0, 4.0])
    x = np.array([10.2, 5.3, 1.5, 1.0, 0.0, 0.0])
    tr = Track(0, "10.0.0.2", 1.0, x, P, np.nan, 0, 30, 2.5)
    other = Track(1, None, 1.0, x + 5, P, np.nan, None, 99)
    truth = VehicleState("zf", 1.0, np.array([10.0, 5.0, 1.0]), np.array([0.5, 0.0, 0.0]),
                         np.array([0, 0, 0, 1.0]), np.zeros(3))
    epoch = Epoch(1.0, "m300", "zf", {"zf": truth}, 11.0, own=np.array([0.0, 5.0, 1.0]))
    epoch.tracks["dpi"] = [other, tr]
    rows = []
    ConsistencyStage(rows, 3, "10.0.0.2", ("dpi", "dpi_learned"))(epoch)
    d = x - np.r_[truth.position, truth.velocity]
    # the line of sight is +east: along it the east error 0.2 m of σ 0.2, across it the
    # north 0.3 (σ 0.3) and up 0.5 (σ 0.5)
    assert rows == [(3, 1.0, "dpi", pytest.approx(0.04 / 0.04 + 0.09 / 0.09 + 0.25 / 0.25),
                     pytest.approx(3 + 0.25 / 1.0), 2.5, pytest.approx(1.0), pytest.approx(2.0),
                     pytest.approx(1.0))]
    assert rows[0][4] == pytest.approx(float(d @ np.linalg.solve(P, d)))


def test_line_of_sight_split_against_a_rotated_frame():
    """Along/across marginals of a random error and covariance equal those computed in a
    frame rotated to put the line of sight on the first axis (scipy's rotation)."""
    from scipy.spatial.transform import Rotation

    from testbed.experiments.replay_consistency import line_of_sight_nees

    rng = np.random.default_rng(5)
    A = rng.normal(size=(3, 3))
    P, d = A @ A.T + np.eye(3), rng.normal(size=3)
    los = rng.normal(size=3)
    los /= np.linalg.norm(los)
    Rm = Rotation.align_vectors([[1.0, 0, 0]], [los])[0].as_matrix()  # los → x
    dr, Pr = Rm @ d, Rm @ P @ Rm.T
    along, across = line_of_sight_nees(d, P, los)
    assert along == pytest.approx(dr[0] ** 2 / Pr[0, 0])
    assert across == pytest.approx(float(dr[1:] @ np.linalg.solve(Pr[1:, 1:], dr[1:])))


@pytest.mark.parametrize("bias", [0.0, 1.2])
def test_an_error_common_to_the_trials_shows_as_the_shared_part(bias):
    """Signed along errors z = b + N(0, 1), b the same in every trial (an estimator's bias in a
    geometry all trials fly). The shared part is b² + 1/R, the within part 1, both by the
    Monte Carlo of R = 10 trials × 400 epochs: the mean of m² (m ~ N(b, 1/R)) has a standard
    error of √(2/R² + 4b²/R)/√400, the within variance √(2/3600); 4 of each are allowed."""
    from testbed.experiments.replay_consistency import shared_part

    rng = np.random.default_rng(7)
    runs, epochs = 10, 400
    z = bias + rng.normal(size=(runs, epochs))
    rows = [(k, round(0.1 * j, 6), "dpi", 0.0, 0.0, 0.0, float(v * v), 0.0, float(v))
            for k in range(runs) for j, v in enumerate(z[k])]
    s = shared_part(rows, runs)
    se_shared = np.sqrt(2 / runs ** 2 + 4 * bias ** 2 / runs) / np.sqrt(epochs)
    assert s["epochs"] == epochs
    assert abs(s["shared"] - (bias ** 2 + 1 / runs)) < 4 * se_shared
    assert abs(s["within"] - 1.0) < 4 * np.sqrt(2 / (runs * epochs - epochs))
    assert s["shared_if_independent"] == pytest.approx(s["within"] / runs)
    assert consistency_summary(rows)["dpi"]["along_shared"] == s
