r"""BIM's inputs and cost matrices for many mappers at once (the BIM stage of
:func:`pipeline.mapper_many.step_many`).

Per mapper, :class:`~pipeline.bim_mapping.BIMMapper` builds a VD view (each VD P-ID's track
updated with it), an AD batch (:meth:`~pipeline.ad_table.ADTable.batch`) and the cost matrix
of the default features (relative position and velocity on the Gaussian kernel, wing type and
colour) with the prevalence weights and the position gate. Each of those is row by row or
mapper by mapper arithmetic of a few dozen small numpy calls; here the rows of all mappers
are stacked for the elementwise steps and one compiled loop computes every mapper's weights
and costs, calling the very kernels the per-mapper path calls (:mod:`pipeline.features`,
:mod:`pipeline.similarity`) on the same inputs, and summing as numpy does (pairwise from 0),
so every cost comes out bit for bit as :meth:`BIMMapper.cost` gives it.

Only the mean-variance kernel is covered: a mapper with other features, another kernel
(``bim_covariance="full"``) or a spoof detector is left to its own :meth:`BIMMapper.cost`
(:func:`batchable`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from .features import D_FLOOR, ContinuousFeature, FeatureSet, _cosine_kernel, _gaussian_kernel
from .kalman import update
from .similarity import _prevalence

_REFERENCE = FeatureSet.default("gaussian")


def _same_feature(f, ref) -> bool:
    if type(f) is not type(ref) or f.name != ref.name:
        return False
    same_code = (f.vd_get.__code__ is ref.vd_get.__code__
                 and f.ad_get.__code__ is ref.ad_get.__code__)
    if isinstance(ref, ContinuousFeature):
        return same_code and f.kernel == "gaussian" and f.l0 == ref.l0
    return same_code


def batchable(mapper) -> bool:
    """Whether ``mapper``'s BIM cost is the one :func:`costs` computes: the default feature
    set on the Gaussian kernel (``bim_covariance="mean"``), no spoof detector."""
    fs = getattr(mapper.features, "_features", None)
    if mapper.spoof_detector is not None or mapper.config.bim_covariance != "mean" or \
            fs is None or len(fs) != len(_REFERENCE):
        return False
    return all(_same_feature(f, r) for f, r in zip(fs.values(), _REFERENCE._features.values(),
                                                   strict=True))


# -- VD views ---------------------------------------------------------------------------------
def vd_views(items: Sequence[tuple]) -> list[dict]:
    """:meth:`BIMMapper.vd_view`'s fields for many mappers. ``items``: per mapper ``(mode,
    vd, observer, R, matching, predicted, H, own_white)`` with ``mode`` the config's
    ``bim_input`` and ``predicted`` the (x, P) of its VD P-IDs' tracks at the step time (for
    ``"track"``). Returns per mapper {position, position_var, velocity, velocity_var} as the
    view holds them (relative; its labels are the VD batch's)."""
    out: list[dict | None] = [None] * len(items)
    track = [k for k, it in enumerate(items) if it[0] == "track"]
    for k, it in enumerate(items):
        if it[0] != "track":
            vd = it[1]
            out[k] = {"position": vd.position, "position_var": vd.position_var,
                      "velocity": vd.velocity, "velocity_var": vd.velocity_var}
    if not track:
        return out
    # copies: the predictions stay as given (a caller may fall back to the per-mapper path)
    pred = {k: (items[k][5][0].copy(), items[k][5][1].copy()) for k in track}
    # the matched rows' Kalman updates, one call per measurement model (rows are independent)
    by_h: dict[bytes, list[int]] = {}
    for k in track:
        if items[k][4].rows.size:
            H = items[k][6]
            by_h.setdefault((H.shape, H.tobytes()), []).append(k)
    for ks in by_h.values():
        sel = [items[k][4].rows for k in ks]
        xs = np.concatenate([pred[k][0][r] for k, r in zip(ks, sel, strict=True)])
        Ps = np.concatenate([pred[k][1][r] for k, r in zip(ks, sel, strict=True)])
        z = np.concatenate([items[k][1].position[r] + items[k][2].position
                            for k, r in zip(ks, sel, strict=True)])
        R = np.concatenate([items[k][3][r] for k, r in zip(ks, sel, strict=True)])
        xu, Pu, _, _ = update(xs, Ps, z, R, items[ks[0]][6])
        a = 0
        for k, r in zip(ks, sel, strict=True):
            e = a + r.size
            pred[k][0][r], pred[k][1][r] = xu[a:e], Pu[a:e]
            a = e
    # relative to each measured own position: its white error adds to the variance
    sizes = [pred[k][0].shape[0] for k in track]
    X = np.concatenate([pred[k][0] for k in track])
    P = np.concatenate([pred[k][1] for k in track])
    o_p = np.repeat(np.array([items[k][2].position for k in track]), sizes, axis=0)
    o_v = np.repeat(np.array([items[k][2].velocity for k in track]), sizes, axis=0)
    w = np.repeat(np.array([np.trace(items[k][7]) / 3 for k in track]), sizes)
    pos = X[:, :3] - o_p
    pvar = np.trace(P[:, :3, :3], axis1=1, axis2=2) / 3 + w
    vel = X[:, 3:6] - o_v
    vvar = np.trace(P[:, 3:6, 3:6], axis1=1, axis2=2) / 3
    a = 0
    for k, n in zip(track, sizes, strict=True):
        e = a + n
        out[k] = {"position": pos[a:e], "position_var": pvar[a:e], "velocity": vel[a:e],
                  "velocity_var": vvar[a:e]}
        a = e
    return out


# -- AD batches -------------------------------------------------------------------------------
def ad_batches(tables, ts, observers, max_age: float) -> list[dict]:
    """:meth:`ADTable.batch` (no exclusions) of many tables at their step times ``ts`` and
    observers: per table {position, position_var, velocity, velocity_var, wing, colour,
    d_ids} (an empty table: zero rows)."""
    live_all, rows, counts = [], [], []
    for tab, t in zip(tables, ts, strict=True):
        live = [b for b in tab.latest.values() if t - b.t <= max_age]
        live_all.append(live)
        counts.append(len(live))
        rows.extend(tab._rows[b.d_id] for b in live)
    out = []
    if not rows:
        e = np.zeros((0, 3))
        return [{"position": e, "position_var": np.zeros(0), "velocity": e,
                 "velocity_var": np.zeros(0), "wing": [], "colour": [], "d_ids": []}
                for _ in tables]
    tb, pos, pvar, vel, vvar = (np.array(x) for x in list(zip(*rows, strict=True))[:5])
    t_rows = np.repeat(np.array(ts, float), counts)
    o_p = np.repeat(np.array([o.position for o in observers]), counts, axis=0)
    o_v = np.repeat(np.array([o.velocity for o in observers]), counts, axis=0)
    o_var = np.repeat(np.array([np.trace(o.position_cov) / 3 for o in observers]), counts)
    tau = t_rows - tb
    has_v = ~np.isnan(vel[:, 0])
    pos = pos + np.where(has_v, tau, 0.0)[:, None] * np.nan_to_num(vel)
    pvar = pvar + np.where(has_v, tau**2 * vvar, 0.0) + o_var
    pos, vel = pos - o_p, vel - o_v
    a = 0
    for live, n in zip(live_all, counts, strict=True):
        e = a + n
        out.append({"position": pos[a:e], "position_var": pvar[a:e], "velocity": vel[a:e],
                    "velocity_var": vvar[a:e], "wing": [b.airframe for b in live],
                    "colour": [b.colour for b in live], "d_ids": [b.d_id for b in live]})
        a = e
    return out


# -- costs ------------------------------------------------------------------------------------
@numba.njit(cache=True)
def _block_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's float sum of ``a[lo:lo+n]`` for n ≤ 128: from 0 below 8, else 8 partial sums."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r = np.empty(8)
    for j in range(8):
        r[j] = a[lo + j]
    i = 8
    while i < n - (n % 8):
        for j in range(8):
            r[j] += a[lo + i + j]
        i += 8
    res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@numba.njit(cache=True)
def _pairwise_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's float sum of ``a[lo:lo+n]`` bit for bit: blocks of up to 128 summed by
    :func:`_block_sum`, longer runs split in two (the first half a multiple of 8) and the
    halves added, walked with an explicit stack (numba's cache cannot hold a recursive
    function)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    s_lo = np.empty(64, np.int64)
    s_n = np.empty(64, np.int64)
    s_st = np.empty(64, np.int64)  # 0: not started, 1: left half running, 2: right half
    s_left = np.empty(64)
    top = 0
    s_lo[0], s_n[0], s_st[0] = lo, n, 0
    ret = 0.0
    while True:
        cl, cn, st = s_lo[top], s_n[top], s_st[top]
        if cn <= 128:
            ret = _block_sum(a, cl, cn)
            top -= 1
            if top < 0:
                return ret
            continue
        n2 = cn // 2
        n2 -= n2 % 8
        if st == 0:
            s_st[top] = 1
            top += 1
            s_lo[top], s_n[top], s_st[top] = cl, n2, 0
        elif st == 1:
            s_left[top] = ret
            s_st[top] = 2
            top += 1
            s_lo[top], s_n[top], s_st[top] = cl + n2, cn - n2, 0
        else:
            ret = s_left[top] + ret
            top -= 1
            if top < 0:
                return ret


@numba.njit(cache=True)
def _zero_missing(a, va):  # pragma: no cover - compiled
    """Copies of ``a`` (n, d) and ``va`` (n,) with the NaN rows zeroed, and those rows."""
    miss = np.zeros(a.shape[0], np.bool_)
    a0, va0 = a.copy(), va.copy()
    for i in range(a.shape[0]):
        for c in range(a.shape[1]):
            if np.isnan(a[i, c]):
                miss[i] = True
        if miss[i]:
            a0[i, :] = 0.0
            va0[i] = 0.0
    return a0, va0, miss


@numba.njit(cache=True)
def _continuous(a, va, b, vb, l0sq):  # pragma: no cover - compiled
    """:func:`pipeline.features.gaussian_cosine`: NaN rows count as 0 in the kernel, D = 1."""
    a0, va0, miss_a = _zero_missing(a, va)
    b0, vb0, miss_b = _zero_missing(b, vb)
    D = _gaussian_kernel(a0, va0, b0, vb0, l0sq, D_FLOOR)
    for i in range(a.shape[0]):
        if miss_a[i]:
            D[i, :] = 1.0
    for j in range(b.shape[0]):
        if miss_b[j]:
            D[:, j] = 1.0
    return D


@numba.njit(cache=True)
def _vectors(codes, conf, vocab, C):  # pragma: no cover - compiled
    """:func:`pipeline.features.categorical_vectors` with local codes ``vocab[codes]``."""
    out = np.empty((codes.shape[0], C))
    for i in range(codes.shape[0]):
        base = (1.0 - conf[i]) / C
        for c in range(C):
            out[i, c] = base
        if codes[i] < 0:
            out[i, :] = np.nan
        else:
            out[i, vocab[codes[i]]] += conf[i]
    return out


@numba.njit(cache=True)
def _vocab(first, second, n_codes):  # pragma: no cover - compiled
    """Local label indices by first appearance in ``first`` then ``second`` (global codes,
    −1 = none), as :class:`~pipeline.features.CategoricalFeature` builds its vocabulary."""
    vocab = np.full(max(n_codes, 1), -1, np.int64)
    n = 0
    for c in first:
        if c >= 0 and vocab[c] < 0:
            vocab[c] = n
            n += 1
    for c in second:
        if c >= 0 and vocab[c] < 0:
            vocab[c] = n
            n += 1
    return vocab, max(n, 1)


@numba.njit(cache=True)
def _costs(v_off, a_off, vp, vpv, vv, vvv, vw, vwc, vc, vcc, ap, apv, av, avv, aw, ac,
           n_codes, l0p, l0v, paper, gate, c_off):  # pragma: no cover - compiled
    """Every mapper's cost matrix, flat (row-major, mapper after mapper), and its count of
    gated pairs; ``gate`` < 0: no position gate."""
    m_count = v_off.shape[0] - 1
    cost = np.empty(c_off[-1])
    n_gated = np.zeros(m_count, np.int64)
    ones_a = np.ones(ap.shape[0])
    empty = np.zeros(0, np.int64)
    w = np.empty(4)
    for k in range(m_count):
        v0, v1, a0, a1 = v_off[k], v_off[k + 1], a_off[k], a_off[k + 1]
        K, N = v1 - v0, a1 - a0
        # weights from the VD-VD similarities of each feature
        Dvv = (_continuous(vp[v0:v1], vpv[v0:v1], vp[v0:v1], vpv[v0:v1], l0p),
               _continuous(vv[v0:v1], vvv[v0:v1], vv[v0:v1], vvv[v0:v1], l0v))
        for f in range(2):
            w[f] = _pairwise_sum(_prevalence(Dvv[f], paper), 0, K) / K
        for f in range(2):
            codes, conf = (vw[v0:v1], vwc[v0:v1]) if f == 0 else (vc[v0:v1], vcc[v0:v1])
            vocab, C = _vocab(codes, empty, n_codes)
            p = _vectors(codes, conf, vocab, C)
            w[2 + f] = _pairwise_sum(_prevalence(_cosine_kernel(p, p, D_FLOOR), paper),
                                     0, K) / K
        total = 0.0
        for f in range(4):
            total += w[f]
        for f in range(4):
            w[f] = w[f] / total if total > 0 else 1.0 / 4
        # VD-AD similarities and the cost Σ w'/D
        Dp = _continuous(vp[v0:v1], vpv[v0:v1], ap[a0:a1], apv[a0:a1], l0p)
        Dv = _continuous(vv[v0:v1], vvv[v0:v1], av[a0:a1], avv[a0:a1], l0v)
        vocab, C = _vocab(vw[v0:v1], aw[a0:a1], n_codes)
        Dw = _cosine_kernel(_vectors(vw[v0:v1], vwc[v0:v1], vocab, C),
                            _vectors(aw[a0:a1], ones_a[a0:a1], vocab, C), D_FLOOR)
        vocab, C = _vocab(vc[v0:v1], ac[a0:a1], n_codes)
        Dc = _cosine_kernel(_vectors(vc[v0:v1], vcc[v0:v1], vocab, C),
                            _vectors(ac[a0:a1], ones_a[a0:a1], vocab, C), D_FLOOR)
        base = c_off[k]
        for i in range(K):
            for j in range(N):
                c = 0.0
                c += w[0] / Dp[i, j]
                c += w[1] / Dv[i, j]
                c += w[2] / Dw[i, j]
                c += w[3] / Dc[i, j]
                if gate >= 0.0:
                    d0 = vp[v0 + i, 0] - ap[a0 + j, 0]
                    d1 = vp[v0 + i, 1] - ap[a0 + j, 1]
                    d2 = vp[v0 + i, 2] - ap[a0 + j, 2]
                    q = 0.0
                    q += d0 * d0
                    q += d1 * d1
                    q += d2 * d2
                    if q > gate * (vpv[v0 + i] + apv[a0 + j]):
                        c = np.inf
                        n_gated[k] += 1
                cost[base + i * N + j] = c
    return cost, n_gated


def costs(bims, views: Sequence[dict], vd_labels: Sequence, ads: Sequence[dict]
          ) -> list[tuple[np.ndarray, int]] | None:
    """Per mapper (its :class:`BIMMapper` in ``bims``, all of one configuration) the cost
    matrix :meth:`BIMMapper.cost` gives for the view ``views[k]`` (labels ``vd_labels[k]`` =
    the VD batch) against ``ads[k]``, and its count of gated pairs; None when an input is not
    finite where the per-mapper path would check it (the caller runs that path: it raises)."""
    codes: dict = {}

    def code(labels):
        return np.array([-1 if lab is None else codes.setdefault(lab, len(codes))
                         for lab in labels], np.int64)

    def cat(arrs, dim=None):
        if not arrs:
            return np.zeros((0, dim)) if dim else np.zeros(0)
        return np.ascontiguousarray(np.concatenate(arrs), dtype=float)

    nv = [len(v["position"]) for v in views]
    na = [len(a["position"]) for a in ads]
    v_off = np.concatenate([[0], np.cumsum(nv)]).astype(np.int64)
    a_off = np.concatenate([[0], np.cumsum(na)]).astype(np.int64)
    c_off = np.concatenate([[0], np.cumsum(np.multiply(nv, na))]).astype(np.int64)
    vp = cat([v["position"] for v in views], 3)
    vpv = cat([v["position_var"] for v in views])
    vv = cat([v["velocity"] for v in views], 3)
    vvv = cat([v["velocity_var"] for v in views])
    ap = cat([a["position"] for a in ads], 3)
    apv = cat([a["position_var"] for a in ads])
    av = cat([a["velocity"] for a in ads], 3)
    avv = cat([a["velocity_var"] for a in ads])
    vw = code([w for vd in vd_labels for w in vd.wing])
    vc = code([c for vd in vd_labels for c in vd.colour])
    aw = code([w for a in ads for w in a["wing"]])
    ac = code([c for a in ads for c in a["colour"]])
    vwc = cat([vd.wing_conf for vd in vd_labels])
    vcc = cat([vd.colour_conf for vd in vd_labels])
    # the per-mapper path refuses NaN variances or similarities (feature_weights,
    # cost_matrix); positions and variances here are finite whenever it would not raise
    if not all(np.isfinite(x).all() for x in (vp, vpv, vvv, ap, apv, avv, vwc, vcc)):
        return None
    b0 = bims[0]
    fs = b0.features._features
    l0p = float(fs["relative_position"].l0) ** 2
    l0v = float(fs["relative_velocity"].l0) ** 2
    gate = -1.0 if b0.position_gate is None else float(b0.position_gate)
    flat, n_gated = _costs(v_off, a_off, vp, vpv, vv, vvv, vw, vwc, vc, vcc, ap, apv, av, avv,
                           aw, ac, len(codes), l0p, l0v, b0.config.weight_rule == "paper",
                           gate, c_off)
    return [(flat[c_off[k]:c_off[k + 1]].reshape(nv[k], na[k]), int(n_gated[k]))
            for k in range(len(views))]
