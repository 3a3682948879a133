"""The range error process fit against Monte Carlo flights of a known process."""

import numpy as np
import pytest

from detectors.errors import DatasetError
from detectors.range_error_process import empirical_autocovariance, fit_error_process

DT = 1 / 30


def _gm(rng, n_flights, n, sigma, tau):
    """First-order Gauss–Markov series (stationary start), one row per flight."""
    a = np.exp(-DT / tau)
    x = np.empty((n_flights, n))
    x[:, 0] = sigma * rng.standard_normal(n_flights)
    q = sigma * np.sqrt(1 - a * a)
    for k in range(1, n):
        x[:, k] = a * x[:, k - 1] + q * rng.standard_normal(n_flights)
    return x


def test_a_per_flight_constant_is_the_slow_part_and_its_time_is_not_resolved():
    # 400 flights of 10 s: a constant per flight (σ 0.10), a 0.3 s part (σ 0.04), white 0.02.
    # The constant's variance is estimated from 400 draws: relative sd √(2/400) = 7 %, so a
    # 25 % band on ρ is > 3 sd. Dropping a fifth of the samples must not bias it.
    rng = np.random.default_rng(1)
    n_f, n = 400, 300
    x = (0.10 * rng.standard_normal((n_f, 1)) + _gm(rng, n_f, n, 0.04, 0.3)
         + 0.02 * rng.standard_normal((n_f, n)))
    x[rng.random(x.shape) < 0.2] = np.nan
    p = fit_error_process(list(x), DT)
    rho = 0.01 / (0.01 + 0.0016 + 0.0004)
    assert p.correlated_fraction == pytest.approx(rho, rel=0.25)
    assert p.correlation_time is None  # τ beyond the 10 s flights
    assert p.fast_tau == pytest.approx(0.3, rel=0.3)
    assert p.fast_fraction == pytest.approx(0.0016 / (0.01 + 0.0016 + 0.0004), rel=0.3)
    assert p.white == pytest.approx(0.0004, abs=0.0003)


def test_a_gauss_markov_error_gets_its_correlation_time():
    # GM τ = 2 s (σ 0.03) + white (σ 0.02) over 300 flights of 14 s: τ is seen over 7 time
    # constants per flight and ~2100 of them in all; 20 % is several sd of its estimate.
    rng = np.random.default_rng(2)
    n_f, n = 300, 420
    x = _gm(rng, n_f, n, 0.03, 2.0) + 0.02 * rng.standard_normal((n_f, n))
    p = fit_error_process(list(x), DT)
    assert p.correlation_time == pytest.approx(2.0, rel=0.2)
    assert p.correlated_fraction == pytest.approx(0.0009 / 0.0013, rel=0.15)


def test_empirical_autocovariance_is_the_mean_of_lagged_products():
    x = [np.array([1.0, 2.0, np.nan, 4.0]), np.array([3.0, -1.0, 2.0])]
    C = empirical_autocovariance(x, 2)
    assert C[0] == pytest.approx((1 + 4 + 16 + 9 + 1 + 4) / 6)
    assert C[1] == pytest.approx((1 * 2 + 3 * -1 + -1 * 2) / 3)
    assert C[2] == pytest.approx((2 * 4 + 3 * 2) / 2)  # (1, nan) has no pair


@pytest.mark.parametrize("series, match", [
    ([np.zeros(100)], "2 flights"),
    ([np.zeros(5), np.zeros(100)], "< 10"),
    ([np.full(100, np.nan), np.full(100, np.nan)], "samples"),
])
def test_bad_flights_are_refused(series, match):
    with pytest.raises(DatasetError, match=match):
        fit_error_process(series, DT)


def test_cli_fit_error_process_writes_the_measured_model_from_a_replay_folder(tmp_path, capsys):
    """``detector fit-error-process`` on a replay folder whose camera ranges carry a known
    process (box size: a per-flight constant; learned: a 1.5 s Gauss–Markov error) writes the
    shipped model with those ρ and τ and the plot; a folder without errors.csv is one line."""
    import json

    from detectors.vd_features import RangeModel
    from testbed.cli import main

    rng = np.random.default_rng(3)
    run = tmp_path / "replay"
    run.mkdir()
    n_f, n = 120, 300
    box = 0.1 * rng.standard_normal((n_f, 1)) + 0.01 * rng.standard_normal((n_f, n))
    learned = _gm(rng, n_f, n, 0.03, 1.5) + 0.01 * rng.standard_normal((n_f, n))
    lines = ["trial,t,method,range_true,range_est,error"]
    for k in range(n_f):
        for j in range(n):
            for method, x in (("vd_only", box), ("vd_learned", learned)):
                est = float(8.0 * np.exp(x[k, j]))
                lines.append(f"{k},{j * DT!r},{method},8.0,{est!r},{est - 8.0!r}")
    (run / "errors.csv").write_text("\n".join(lines) + "\n")
    (run / "summary.json").write_text(json.dumps({"camera_hz": 30.0, "seed": 5, "trials": n_f}))
    out = tmp_path / "out"
    assert main(["detector", "fit-error-process", "--replay", str(run), "--out", str(out)]) == 0
    m = RangeModel.load(out / "range_model.json", head=None)
    shipped = RangeModel.load(head=None)
    assert (m.c, m.b, m.sigma_ln, m.centre_m) == (shipped.c, shipped.b, shipped.sigma_ln,
                                                  shipped.centre_m)
    # ρ of the box: 0.01 / (0.01 + 0.0001); 120 flights give the constant's variance to
    # √(2/120) = 13 % relative, so 40 % is 3 sd
    assert m.correlated_fraction[0] == pytest.approx(0.01 / 0.0101, rel=0.4)
    assert m.correlation_time[0] is None
    assert m.correlation_time[1] == pytest.approx(1.5, rel=0.3)
    # the fast part is written beside them (its time only where it has a share)
    for k in (0, 1):
        assert 0 <= m.fast_fraction[k] < 1
        assert (m.fast_time[k] is None) == (m.fast_fraction[k] == 0)
    assert "seed 5" in m.source and (out / "range_error_process.png").stat().st_size > 0
    capsys.readouterr()
    (run / "errors.csv").unlink()
    assert main(["detector", "fit-error-process", "--replay", str(run), "--out",
                 str(tmp_path / "o2")]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "errors.csv" in err[0], err
