"""One epoch of many independent :class:`~pipeline.mapper.DPIMapper` objects (a swarm's
observers), their filter-bank work batched across them.

:func:`step_many` runs :meth:`DPIMapper.step`'s stages in the same order for every mapper, but
stage by stage over all mappers: where a stage queries or updates the tracks' IMM bank, each
mapper's call is collected (:class:`_BankCalls` stands in for its bank), and the calls of all
mappers run as one on their merged rows (:class:`~pipeline.merged_bank.MergedBanks`). Each
mapper sees exactly the calls, in exactly the order, that its own step makes, and a row's
result does not depend on the other rows of a batch, so every mapper ends in the state (and
returns the tracks) its own :meth:`~DPIMapper.step` would give, bit for bit. The births of
all mappers are added at once (:meth:`~pipeline.tracks.TrackStore.birth_many`), the VD records
of all mappers are converted in one call (:func:`~pipeline.step_input.convert_vd_many`), and
BIM's views, AD batches and cost matrices are computed for all due mappers at once
(:mod:`pipeline.bim_batch`; mappers on other features or full covariances run their own
BIM), each then matched on its own. Mappers the merge does not cover (no IMM, an
observer-following mode, a spoof detector, a VD range-error state, differing configurations)
step one by one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import bim_batch
from .errors import InputError
from .mapper import DPIMapper
from .merged_bank import MergedBanks, mergeable
from .pids import ADPID, VDPID, ObserverState
from .step_input import convert_vd, convert_vd_many, validate_step
from .tracks import Track, TrackStore

StepInput = tuple[float, ObserverState, Sequence[VDPID], Sequence[ADPID]]


class _BankCalls:
    """A mapper's bank during a stage: reads go to the real bank, ``predicted`` answers from
    results computed beforehand, and the mutating calls are recorded (their return values are
    unused by the stages, counters are booked after the merged run)."""

    def __init__(self, bank, predicted=None):
        self.real = bank
        self._predicted = predicted
        self.calls: list[tuple[str, tuple]] = []
        self.late0, self.rejected0 = bank.late, bank.rejected  # before the recorded calls

    def __len__(self) -> int:
        return len(self.real)

    def __getattr__(self, name):
        if name in ("bias", "dim", "colour", "t", "modes", "late", "rejected"):
            return getattr(self.real, name)
        raise AttributeError(f"_BankCalls: the batched step does not cover bank.{name}")

    def predicted(self, idx, t):
        want_idx, want_t, x, P = self._predicted
        if not (np.array_equal(idx, want_idx) and (np.asarray(t) == want_t).all()):
            raise RuntimeError("_BankCalls: a stage asked for another prediction than the "
                               "one computed for it")
        return x, P

    def update(self, idx, t, z, R, H, check: bool = True):
        self.calls.append(("update", (idx, t, z, R, H)))
        return np.ones(len(idx), bool)

    def update_gated(self, idx, t, z, R, H, gate, gate_dims: int = 3, check: bool = True):
        self.calls.append(("update_gated", (idx, t, z, R, H, gate, gate_dims)))
        n = len(idx)
        return np.zeros(n, bool), np.zeros(n, bool)

    def predict_to(self, idx, t):
        self.calls.append(("predict_to", (idx, t)))
        return np.ones(len(idx), bool)


def _batchable(mappers: Sequence[DPIMapper]) -> bool:
    if not mappers:
        return False
    c0 = mappers[0].config
    return mergeable([m.store.bank for m in mappers]) and all(
        m.config == c0 and m.spoof_detector is None and not m.store.coloured
        and m.store.bank.analysis is None and m.config.camera_outlier_dof is None
        for m in mappers)


def _merged_predicted(mappers, queries, merged: MergedBanks | None = None):
    """``queries`` {k: (rows, t)}: every mapper's predicted mixture at once, {k: (x, P)};
    ``merged``: all mappers' banks merged (else the queried ones are merged for this call)."""
    if not queries:
        return {}
    ks = list(queries)
    rows = [queries[k][0] for k in ks]
    if merged is None:
        mb = MergedBanks([mappers[k].store.bank for k in ks])
        idx = mb.rows(rows)
    else:
        mb, idx = merged, merged.rows_of(ks, rows)
    t = np.concatenate([np.full(len(r), queries[k][1]) for k, r in zip(ks, rows, strict=True)])
    x, P = mb.bank.predicted(idx, t)
    sizes = [len(r) for r in rows]
    return {k: (xk, Pk) for k, xk, Pk in zip(ks, mb.split(x, sizes), mb.split(P, sizes),
                                             strict=True)}


def _key(call) -> tuple:
    """What must agree for calls to run merged: kind, H, gate."""
    kind, a = call
    if kind == "predict_to":
        return (kind,)
    H = a[4]
    return (kind, H.shape, H.tobytes(), *a[5:])


def _times(args) -> np.ndarray:
    """The calls' times, one per row (a call's time is one for all its rows, or one each)."""
    return np.concatenate([a[1] if isinstance(a[1], np.ndarray) and a[1].dtype == float
                           and a[1].shape == np.shape(a[0])
                           else np.broadcast_to(np.asarray(a[1], float), np.shape(a[0]))
                           for a in args])


def _run_calls(mappers, proxies: dict[int, _BankCalls], merged: MergedBanks) -> dict[int, list]:
    """Run the recorded calls of every mapper merged: round ``j`` runs each mapper's ``j``-th
    call, those that agree (:func:`_key`) as one call on ``merged`` (every mapper's bank, its
    rows shared: :meth:`MergedBanks.shared`), so a mapper's calls run in its own order and
    see each other's results; returns per mapper the ``gated`` mask of each ``update_gated``
    call."""
    gated: dict[int, list] = {k: [] for k in proxies}
    depth = max((len(p.calls) for p in proxies.values()), default=0)
    for j in range(depth):
        groups: dict[tuple, list[int]] = {}
        for k, p in proxies.items():
            if len(p.calls) > j:
                groups.setdefault(_key(p.calls[j]), []).append(k)
        for key, ks in groups.items():
            args = [proxies[k].calls[j][1] for k in ks]
            mb = merged
            idx = mb.rows_of(ks, [a[0] for a in args])
            t = _times(args)
            if key[0] == "predict_to":
                mb.bank.predict_to(idx, t)
            else:
                z = np.concatenate([a[2] for a in args])
                R = np.concatenate([a[3] for a in args])
                if key[0] == "update":
                    mb.bank.update(idx, t, z, R, args[0][4], check=False)
                else:
                    _, g = mb.bank.update_gated(idx, t, z, R, args[0][4], args[0][5],
                                                args[0][6], check=False)
                    for k, gk in zip(ks, mb.split(g, [len(a[0]) for a in args]), strict=True):
                        gated[k].append(gk)
            mb.settle()
    return gated


def _staged(mappers, proxies, stage, merged: MergedBanks) -> dict[int, list]:
    """Run ``stage(k)`` for every mapper in ``proxies`` with its bank recording, then the
    recorded calls merged (on ``merged``, :func:`_run_calls`); each mapper's bank is put back
    before the merged run."""
    for k, p in proxies.items():
        mappers[k].store.bank = p
        try:
            stage(k)
        finally:
            mappers[k].store.bank = p.real
    return _run_calls(mappers, proxies, merged)


def _bim_one_by_one(mappers, due, pre, Rw, match, track_of, queries, found) -> None:
    """Each due mapper's own BIM (its VD view read from the merged prediction)."""
    for k in due:
        m = mappers[k]
        t, obs, _, _, vd, _, _ = pre[k]
        bank = m.store.bank
        if k in found:
            m.store.bank = _BankCalls(bank, (*queries[k], *found[k]))
        try:
            bim_vd = m.bim.vd_view(m.store, t, obs, vd, Rw[k], match[k], track_of[k],
                                   m._own_white)
        finally:
            m.store.bank = bank
        m.bim.assign(m.store, bim_vd, m.ad_batch(t, obs), track_of[k], m.ad, m._own_bias_var)


def _bim_batched(mappers, due, pre, Rw, match, track_of, found) -> bool:
    """The due mappers' BIM with the views, AD batches and costs of all of them computed at
    once (:mod:`pipeline.bim_batch`), then each mapper's matching; False (nothing changed)
    when an input would make the per-mapper path raise."""
    items = []
    for k in due:
        m, (_, obs, _, _, vd, _, _) = mappers[k], pre[k]
        items.append((m.bim.config.bim_input, vd, obs, Rw[k], match[k], found.get(k),
                      m.store.vd_model, m._own_white))
    ads = bim_batch.ad_batches([mappers[k].ad_table for k in due], [pre[k][0] for k in due],
                               [pre[k][1] for k in due], mappers[due[0]].config.ad_max_age)
    keep = [q for q, a in enumerate(ads) if len(a["d_ids"])]
    if not keep:
        return True
    views = bim_batch.vd_views([items[q] for q in keep])
    res = bim_batch.costs([mappers[due[q]].bim for q in keep], views,
                          [pre[due[q]][4] for q in keep], [ads[q] for q in keep])
    if res is None:
        return False
    for q, (cost, n_gated) in zip(keep, res, strict=True):
        k = due[q]
        m = mappers[k]
        m.counters["bim_runs"] += 1
        m.counters["bim_gated_pairs"] += n_gated
        m.bim.apply(m.store, ads[q]["d_ids"], cost, track_of[k], m.ad, m._own_bias_var)
    return True


def _checked_inputs(mappers, inputs) -> list[tuple]:
    """Per mapper ``(t, observer, vd_pids, beacons, vd, R, error_var)``: the checked input
    and its converted VD, all mappers' VD records converted at once (each list first
    corrected by its mapper's range-scale registration, as :func:`convert_vd` does; the
    batched mappers carry no VD error states, so ``error_var`` is None); the first bad input
    raises what the mappers' own steps, in order, raise."""
    checked = []
    for m, (t, obs, vd_pids, beacons) in zip(mappers, inputs, strict=True):
        try:
            checked.append(validate_step(t, obs, vd_pids, beacons, m.t,
                                         m.config.vd_time_tolerance))
        except Exception:
            for mk, (tk, pids, _) in zip(mappers, checked, strict=False):
                convert_vd(pids, tk, mk.config.mucm_variant, mk.registration)  # fails first?
            raise
    variant = mappers[0].config.mucm_variant
    corrected = [pids if m.registration is None else m.registration.correct(pids, t)
                 for m, (t, pids, _) in zip(mappers, checked, strict=True)]
    conv = [(vd, R, None) for vd, R in convert_vd_many(corrected, variant)]
    return [(t, inp[1], pids, beacons, vd, R, ev)
            for (t, pids, beacons), inp, (vd, R, ev) in zip(checked, inputs, conv, strict=True)]


def step_many(mappers: Sequence[DPIMapper], inputs: Sequence[StepInput]) -> list[list[Track]]:
    """``[m.step(*a) for m, a in zip(mappers, inputs)]`` (each ``a`` = (t, observer, vd_pids,
    beacons)), batched across the mappers (module docstring). Every input is checked before
    any mapper changes: a bad one raises (as :meth:`DPIMapper.step`) and leaves all of them
    as they were. The mappers must be distinct objects."""
    if len(mappers) != len(inputs):
        raise InputError(f"step_many: {len(mappers)} mappers but {len(inputs)} inputs")
    if not _batchable(mappers):
        return [m.step(*a) for m, a in zip(mappers, inputs, strict=True)]
    n = len(mappers)
    pre = _checked_inputs(mappers, inputs)
    Rw = [m._observe_self(p[0], p[1], p[5]) for m, p in zip(mappers, pre, strict=True)]

    # association: every mapper's tracks predicted to its step time, at once
    queries = {k: (np.arange(len(mappers[k].store)), pre[k][0]) for k in range(n)
               if len(mappers[k].store) and len(pre[k][4])}
    found = _merged_predicted(mappers, queries)
    match, track_of = [None] * n, [None] * n
    for k, m in enumerate(mappers):
        t, obs, _, _, vd, R, _ = pre[k]
        bank = m.store.bank
        if k in found:
            m.store.bank = _BankCalls(bank, (*queries[k], *found[k]))
        try:
            match[k], track_of[k] = m.vd_updater.associate(m.store, t, vd.position, R,
                                                           obs.position, m._own_white)
        finally:
            m.store.bank = bank
    # births: every mapper's left-over points started as tracks, their rows added at once
    born = [(k, b) for k, m in enumerate(mappers)
            if (b := m._birth_states(pre[k][1], pre[k][4], Rw[k], track_of[k])) is not None]
    rows = TrackStore.birth_many([mappers[k].store for k, _ in born], [b[1] for _, b in born],
                                 [b[2] for _, b in born], [pre[k][0] for k, _ in born])
    for (k, b), r in zip(born, rows, strict=True):
        track_of[k][b[0]] = r
        mappers[k].counters["births"] += int(b[0].size)
    fresh = [mappers[k]._receive_beacons(pre[k][0], pre[k][3]) for k in range(n)]
    # from here to the deaths no bank adds or removes rows: one merge, its rows shared with
    # the banks, serves BIM's prediction, the bias resets and every merged call
    merged = MergedBanks.shared([m.store.bank for m in mappers])

    # BIM: the VD P-IDs' tracks predicted to the step time, at once, then each mapper's BIM
    due = [k for k, m in enumerate(mappers)
           if m.bim.due(len(pre[k][4]), len(m.ad_table), bool(fresh[k]))]
    queries = {k: (track_of[k], pre[k][0]) for k in due
               if mappers[k].bim.config.bim_input == "track"}
    found = _merged_predicted(mappers, queries, merged)
    if not (due and all(bim_batch.batchable(mappers[k]) for k in due)
            and _bim_batched(mappers, due, pre, Rw, match, track_of, found)):
        _bim_one_by_one(mappers, due, pre, Rw, match, track_of, queries, found)

    # beacon fusion at the beacons' time stamps, merged; then the counts each mapper keeps
    proxies = {k: _BankCalls(mappers[k].store.bank) for k in range(n) if fresh[k]}
    gated = _staged(mappers, proxies, lambda k: mappers[k].beacon_fuser.fuse(
        mappers[k].store, fresh[k]), merged)
    for k, p in proxies.items():
        ctr = mappers[k].counters
        ctr["gated_beacons"] += int(sum(int(g.sum()) for g in gated[k]))
        ctr["late_beacons"] += p.real.late - p.late0
        ctr["late_beacons_dropped"] += p.real.rejected - p.rejected0

    # VD updates of the associated tracks, merged
    proxies = {k: _BankCalls(mappers[k].store.bank) for k in range(n)}
    _staged(mappers, proxies, lambda k: mappers[k].vd_updater.update(
        mappers[k].store, pre[k][0], match[k], track_of[k], pre[k][4].position,
        pre[k][1].position, Rw[k], pre[k][6]), merged)
    for k, m in enumerate(mappers):
        if m.registration is not None and fresh[k]:
            m._register(pre[k][0], pre[k][2], track_of[k], fresh[k])

    # coasting to the step time, merged; then deaths and the records
    proxies = {k: _BankCalls(mappers[k].store.bank) for k in range(n)}
    _staged(mappers, proxies, lambda k: mappers[k].store.coast_to(pre[k][0]), merged)
    out = []
    for k, m in enumerate(mappers):
        m._tracks = m._delete_and_record(pre[k][0], track_of[k])
        out.append(m._tracks)
    return out

