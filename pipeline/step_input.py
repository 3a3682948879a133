"""A mapper step's input: the checks that come before any state change, and VD records turned
into relative points with covariances (MUCM for polar measurements)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ._checks import check_covariance
from .errors import InputError, OutOfOrderError
from .features import VDBatch
from .kalman import CorrelatedRangeError
from .mucm import convert
from .pids import ADPID, VDPID, ObserverState, PolarMeasurement
from .range_scale import RangeScaleRegistration


def validate_step(t, observer, vd_pids, beacons, t_prev: float | None,
                  vd_time_tolerance: float) -> tuple[float, list[VDPID], list[ADPID]]:
    """``(t, vd_pids, beacons)`` as float and lists, after checking them: ``t`` finite and not
    before ``t_prev`` (:class:`OutOfOrderError`), ``observer`` an :class:`ObserverState`, every
    VD P-ID stamped within ``vd_time_tolerance`` [s] of ``t`` and no beacon from after ``t``
    (:class:`InputError`)."""
    t = float(t)
    if not np.isfinite(t):
        raise InputError("t: must be finite")
    if not isinstance(observer, ObserverState):
        raise InputError(f"observer: expected an ObserverState, got {type(observer).__name__}")
    if t_prev is not None and t < t_prev:
        raise OutOfOrderError(f"step at t={t} s after a step at t={t_prev} s")
    vd_pids, beacons = list(vd_pids), list(beacons)
    tol = vd_time_tolerance
    for p in vd_pids:
        if not isinstance(p, VDPID):
            raise InputError(f"vd_pids: expected VDPID records, got {type(p).__name__}")
        if abs(p.t - t) > tol:
            raise InputError(f"vd_pids: a VD P-ID at t={p.t} s is {p.t - t:+.4g} s off the "
                             f"step time {t} s (tolerance vd_time_tolerance = {tol} s)")
    for b in beacons:
        if not isinstance(b, ADPID):
            raise InputError(f"beacons: expected ADPID records, got {type(b).__name__}")
        if b.t > t + 1e-9:
            raise InputError(f"beacon {b.d_id!r} at t={b.t} s is after the step time {t} s")
    return t, vd_pids, beacons


def convert_vd(vd_pids: Sequence[VDPID], t: float, variant: str,
               registration: RangeScaleRegistration | None,
               carried: CorrelatedRangeError | None = None, range_carried: bool = True):
    """``(vd, R, R_white, error_var, error_tau)``: :func:`vd_batch` of ``vd_pids`` after
    dividing biased ranges by their source's registered scale (``registration``, read only),
    refusing a point or covariance that is not finite or not positive definite
    (:class:`InputError`). With VD error states on the tracks (``carried``, their layout), also
    each point's covariance without the correlated errors the states carry, and per point and
    state (M, size) the variance and correlation time the point declares
    (:func:`correlated_variances`); else those three are None. ``range_carried=False``: the
    ``range_bias_sigma`` part stays folded into R and its state's variance is 0."""
    if registration is not None:
        vd_pids = registration.correct(vd_pids, t)
    vd, R = vd_batch(vd_pids, variant)
    if not (np.isfinite(vd.position).all() and np.isfinite(R).all()):
        raise InputError("vd_pids: a measurement converts to a non-finite point or "
                         "covariance (magnitudes beyond float range)")
    if len(vd):  # e.g. all σ = 0: round-off makes R indefinite, S could not be inverted
        check_covariance("vd_pids (converted position covariance)", R, 3)
    if carried is None:
        return vd, R, None, None, None
    return vd, R, *declared_errors(vd.pids, variant, carried, range_carried)


def declared_errors(vd_pids: Sequence[VDPID], variant: str, carried: CorrelatedRangeError,
                    range_carried: bool = True):
    """``(R_white, error_var, error_tau)`` of points ``vd_pids`` (already corrected by any
    registration) for VD error states of layout ``carried``: each point's covariance without
    the correlated errors the states carry, and per point and state (M, size) the variance
    and correlation time it declares (:func:`correlated_variances`; ``range_carried`` as in
    :func:`convert_vd`)."""
    R_white = vd_batch(vd_pids, variant, carried, range_carried)[1]
    m = carried.size
    declared = [correlated_variances(p.polar, carried, range_carried) for p in vd_pids]
    error_var = np.array([v for v, _ in declared]).reshape(len(vd_pids), m)
    error_tau = np.array([tau for _, tau in declared]).reshape(len(vd_pids), m)
    if len(vd_pids):
        check_covariance("vd_pids (converted white covariance)", R_white, 3)
    return R_white, error_var, error_tau


def correlated_variances(pm: PolarMeasurement | None, carried: CorrelatedRangeError,
                         range_carried: bool = True) -> tuple[list[float], list[float]]:
    """``(variances, taus)`` of the VD error states of layout ``carried`` for one polar
    measurement: the ``range_bias_sigma`` part's (variance 0 when not declared or not
    ``range_carried``; τ its ``range_bias_tau`` if declared), then the two cross angles'
    ``(σ_θ cos φ)²`` and ``σ_φ²`` of ``angle_bias_sigma``, then with the layout's ``fast_tau``
    the range's fast part ``range_fast_sigma²`` (τ its ``range_fast_tau``); the other τ the
    layout's."""
    taus = [float(x) for x in carried.taus]
    if pm is None:
        return [0.0] * carried.size, taus
    out = [0.0 if pm.range_bias_sigma is None or not range_carried
           else pm.range_bias_sigma**2]
    if pm.range_bias_tau is not None:
        taus[0] = float(pm.range_bias_tau)
    if carried.angle_tau is not None:
        a = pm.angle_bias_sigma or (0.0, 0.0)
        out += [(a[0] * math.cos(pm.phi))**2, a[1]**2]
    if carried.fast_tau is not None:
        out.append(pm.range_fast_sigma**2 if pm.range_fast_sigma else 0.0)
        if pm.range_fast_sigma:
            taus[3] = float(pm.range_fast_tau)
    return out, taus


def vd_batch(pids: Sequence[VDPID], variant: str = "mucm",
             carried: CorrelatedRangeError | None = None, range_carried: bool = True):
    """VD records → (:class:`VDBatch`, R (K, 3, 3)), positions relative [m]. A polar
    measurement's correlated errors (``range_bias_sigma``, ``angle_bias_sigma``) enter R as
    white (:attr:`~pipeline.pids.PolarMeasurement.total_sigma_r` and the total angles), except
    those the tracks carry as states (``carried``, their layout; the range's only with
    ``range_carried``)."""
    k = len(pids)
    pos = np.empty((k, 3))
    R = np.empty((k, 3, 3))
    polar = [i for i, p in enumerate(pids) if p.polar is not None]
    angles = carried is not None and carried.angle_tau is not None
    fast = carried is not None and carried.fast_tau is not None
    if polar:
        pm = np.array([[q.r, q.theta, q.phi,
                        q.white_sigma_r(carried is not None and range_carried, fast),
                        q.sigma_theta if angles else q.total_sigma_theta,
                        q.sigma_phi if angles else q.total_sigma_phi]
                       for q in (pids[i].polar for i in polar)])
        pos[polar], R[polar] = convert(*pm.T, variant=variant)
    for i, p in enumerate(pids):
        if p.polar is None:
            pos[i], R[i] = p.position, p.position_cov
    vel = np.full((k, 3), np.nan)
    vvar = np.zeros(k)
    vcov = np.full((k, 3, 3), np.nan)
    for i, p in enumerate(pids):
        if p.velocity is not None:
            vel[i], vcov[i] = p.velocity, p.velocity_cov
            vvar[i] = np.trace(p.velocity_cov) / 3
    batch = VDBatch(pos, np.trace(R, axis1=1, axis2=2) / 3, vel, vvar,
                    [p.wing_type for p in pids], np.array([p.wing_confidence for p in pids]),
                    [p.colour for p in pids], np.array([p.colour_confidence for p in pids]),
                    pids, R, vcov)
    return batch, R


def convert_vd_many(pid_lists: Sequence[Sequence[VDPID]], variant: str
                    ) -> list[tuple[VDBatch, np.ndarray]]:
    """``[convert_vd(p, t, variant, None)[:2] for p in pid_lists]`` (no registration, no
    white split) in one conversion and one check of all the lists' records: every step of
    :func:`vd_batch` is row by row, so each list's rows come out as from its own call. A
    failing check is left to the per-list calls, which raise as they would."""
    sizes = [len(p) for p in pid_lists]
    flat = [p for pids in pid_lists for p in pids]
    vd, R = vd_batch(flat, variant)
    ok = np.isfinite(vd.position).all() and np.isfinite(R).all()
    if ok and len(vd):
        try:
            check_covariance("vd_pids (converted position covariance)", R, 3)
        except InputError:
            ok = False
    if not ok:
        return [convert_vd(p, 0.0, variant, None)[:2] for p in pid_lists]
    out, a = [], 0
    for pids, n in zip(pid_lists, sizes, strict=True):
        e = a + n
        part = VDBatch(vd.position[a:e], vd.position_var[a:e], vd.velocity[a:e],
                       vd.velocity_var[a:e], vd.wing[a:e], vd.wing_conf[a:e], vd.colour[a:e],
                       vd.colour_conf[a:e], pids, R[a:e], vd.velocity_cov[a:e])
        out.append((part, R[a:e]))
        a = e
    return out
