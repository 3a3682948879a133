"""The replay's offline smoothed row, ``dpi_smoothed``: the ``dpi`` mapper's track of the target,
smoothed over the whole trial by RTS (:func:`pipeline.smoothing.smooth_cv_track`) on its whole
state — position, velocity and the Gauss–Markov states the track carries (the sender's GNSS
bias, the camera's range error), each with its own τ and stationary variance.

Non-causal: each estimate uses the trial's later measurements too, so it is a reference for what
the camera and the beacons allow offline, never an input to the causal rows. Per epoch
:class:`TrackLogStage` keeps the target track's filtered state; after the trial
:func:`smoothed_rows` smooths every stretch held by one track (one P-ID) and gives one row per
epoch, measured from the observer's own position like every other method.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from pipeline.mapper import DPIMapper
from pipeline.mapper_config import MapperConfig
from pipeline.smoothing import smooth_cv_track
from testbed.experiments.replay_epoch import Epoch
from testbed.experiments.replay_estimators import best_track

METHOD = "dpi_smoothed"


@dataclasses.dataclass(frozen=True)
class TrackSample:
    """The target track at one epoch: P-ID, time [s], its filtered whole state ``x`` (n,),
    ``P`` (n, n) (position and velocity first), the correlation times ``taus`` [s] and
    stationary variances ``variances`` (n − 6,) of the states after the first six, mode
    probabilities (None: one model), the observer's own position and the true range [m]."""

    p_id: int
    t: float
    x: np.ndarray
    P: np.ndarray
    mu: np.ndarray | None
    own: np.ndarray
    truth: float
    taus: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    variances: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))


def _whole_state(mapper: DPIMapper, p_id: int):
    """``(x, P, taus, variances)`` of track ``p_id``'s row in ``mapper``'s bank."""
    bank = mapper.bank
    row = int(np.flatnonzero(mapper.store.p_ids == p_id)[0])
    x, P = bank.estimate()
    taus, var = [], []
    if bank.bias is not None:
        taus += [mapper.config.gnss_tau] * 3
        var += list(bank.bias_var[row])
    if getattr(bank, "colour", None) is not None:
        taus += list(bank.colour_tau[row])
        var += list(bank.colour_var[row])
    return x[row].copy(), P[row].copy(), np.array(taus, float), np.array(var, float)


class TrackLogStage:
    """Appends the target track of mapper ``name`` to ``samples`` every epoch it exists; with
    the :class:`DPIMapper` itself (``mapper``), its whole state, else position and velocity."""

    def __init__(self, samples: list, target_d_id: str, name: str = "dpi",
                 mapper: DPIMapper | None = None):
        self.samples, self.d_id, self.name, self.mapper = samples, target_d_id, name, mapper

    def __call__(self, epoch: Epoch) -> None:
        tr = best_track(epoch.tracks.get(self.name, ()), self.d_id)
        if tr is None:
            return
        if self.mapper is None:
            x, P, taus, var = tr.x, tr.P, np.zeros(0), np.zeros(0)
        else:
            x, P, taus, var = _whole_state(self.mapper, tr.p_id)
        self.samples.append(TrackSample(tr.p_id, epoch.t, x, P, tr.mode_probabilities,
                                        epoch.own.copy(), epoch.truth, taus, var))


def _sigma_a2(samples: list[TrackSample], config: MapperConfig) -> np.ndarray:
    """The white-acceleration variance of each epoch's mode mix (Σ μ_j σ_j²)."""
    if config.imm is None:
        return np.full(len(samples), config.sigma_a**2)
    s2 = np.square(config.imm.sigma_a)
    return np.array([float(np.dot(s.mu, s2)) if s.mu is not None else float(s2.max())
                     for s in samples])


def smoothed_rows(samples: list[TrackSample], trial: int,
                  config: MapperConfig | None = None) -> list[tuple[int, float, str, float, float]]:
    """``(trial, t, "dpi_smoothed", range_true, range_est)`` per logged epoch: every stretch of
    consecutive epochs held by one P-ID smoothed on its own (a new P-ID restarts the track)."""
    config = config or MapperConfig()
    rows = []
    start = 0
    for end in range(1, len(samples) + 1):
        if end < len(samples) and samples[end].p_id == samples[start].p_id:
            continue
        seg = samples[start:end]
        extra = seg[0].taus.size > 0
        x, _ = smooth_cv_track(np.array([s.t for s in seg]), np.array([s.x for s in seg]),
                               np.array([s.P for s in seg]), _sigma_a2(seg, config),
                               np.array([s.taus for s in seg]) if extra else None,
                               np.array([s.variances for s in seg]) if extra else None)
        rows += [(trial, round(s.t, 6), METHOD, s.truth, float(np.linalg.norm(x[k, :3] - s.own)))
                 for k, s in enumerate(seg)]
        start = end
    return rows
