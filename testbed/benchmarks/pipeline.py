"""DPI-Mapping pipeline benchmarks: one mapper epoch per K, similarity, BIM against
linear_sum_assignment, the batched Kalman filter against filterpy, and BIM's optimality gaps."""

from __future__ import annotations

import time

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter

from pipeline.assignment import hungarian, objective
from pipeline.bim import bim_match
from pipeline.features import FeatureSet
from pipeline.imm import IMMBank
from pipeline.kalman import (
    H_BEACON_POSITION,
    H_POSITION,
    H_VD_BIASED,
    ConstantVelocity,
    GaussMarkovBias,
    KalmanBank,
)
from pipeline.mapper import DPIMapper, MapperConfig, vd_batch
from pipeline.similarity import cost_matrix, feature_weights
from testbed.benchmarks.registry import BenchContext, BenchRow, median_time, register
from testbed.experiments.bim_study import brute_force_study, f1_gap_study
from testbed.experiments.synthetic_swarm import SwarmConfig, SyntheticSwarm

K_VALUES = (10, 40, 140, 500)


def _epochs(k: int, n: int, seed: int):
    swarm = SyntheticSwarm(SwarmConfig(k=k), np.random.default_rng(seed))
    return [swarm.step() for _ in range(n)]


def _median_step(mapper: DPIMapper, eps, warm: int) -> tuple[float, float]:
    """Median wall and process-CPU time [s] of one step (CPU time is less disturbed when
    other jobs share the cores)."""
    for ep in eps[:warm]:
        mapper.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
    wall, cpu = [], []
    for ep in eps[warm:]:
        t0, c0 = time.perf_counter(), time.process_time()
        mapper.step(ep.t, ep.observer, ep.vd_pids, ep.beacons)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall)), float(np.median(cpu))


@register("pipeline")
def epoch(ctx: BenchContext) -> list[BenchRow]:
    """Median DPIMapper.step on a synthetic swarm of K neighbours (10 Hz, 1 Hz beacons):
    MUCM, association, KF predict/update of every track, beacon fusion, and similarity + BIM
    (default: when beacons arrived — nearly every epoch from K = 40; ``every``: forced); the
    default (IMM) against the same mapper with one CV model, in the same run."""
    rows = []
    for k in K_VALUES:
        n = 10 + ctx.repeats(40 if k <= 140 else 15)
        eps = _epochs(k, n, ctx.seed)
        t_def, c_def = _median_step(DPIMapper(), eps, 10)
        t_cv, c_cv = _median_step(DPIMapper(MapperConfig(imm=None)), eps, 10)
        t_all, c_all = _median_step(DPIMapper(MapperConfig(bim_every_epoch=True)), eps, 10)
        rows.append(BenchRow("pipeline", f"epoch_K{k}", 1e3 * t_def, "ms", baseline=1e3 * t_cv,
                             ratio=t_def / t_cv,
                             note=f"BIM when beacons arrived (paper), IMM tracks; baseline: one "
                                  f"CV model; CPU {1e3 * c_def:.2f} ms vs {1e3 * c_cv:.2f} ms",
                             extra={"cpu_ms": 1e3 * c_def, "cpu_ms_cv": 1e3 * c_cv}))
        rows.append(BenchRow("pipeline", f"epoch_bim_every_epoch_K{k}", 1e3 * t_all, "ms",
                             note=f"similarity + BIM + association + KF every epoch; CPU "
                                  f"{1e3 * c_all:.2f} ms", extra={"cpu_ms": 1e3 * c_all}))
    return rows


@register("pipeline")
def similarity(ctx: BenchContext) -> list[BenchRow]:
    """Dynamic weights + harmonic-mean cost matrix (4 default features), K VD × K AD."""
    rows = []
    fs = FeatureSet.default()
    for k in K_VALUES:
        eps = _epochs(k, 12, ctx.seed)
        m = DPIMapper()
        for e in eps:
            m.step(e.t, e.observer, e.vd_pids, e.beacons)
        vd, _ = vd_batch(eps[-1].vd_pids)
        ad = m.ad_batch(m.t, m.observer)

        def run(vd=vd, ad=ad):
            cost_matrix(fs.vd_ad(vd, ad), feature_weights(fs.vd_vd(vd)))

        rows.append(BenchRow("pipeline", f"similarity_K{k}", 1e3 * median_time(
            run, ctx.repeats(50)), "ms", note=f"{len(vd)} VD x {len(ad)} AD"))
    return rows


@register("pipeline")
def bim_vs_lsa(ctx: BenchContext) -> list[BenchRow]:
    """BIM (default: auction increment + exchange) against scipy's linear_sum_assignment on the
    same K × K matrices, costs U[1, 10]: time ratio and mean relative f1 gap."""
    rows = []
    rng = np.random.default_rng(ctx.seed)
    bim_match(rng.uniform(1, 10, (5, 5)))  # compile
    for k in K_VALUES:
        mats = [rng.uniform(1, 10, (k, k)) for _ in range(5)]
        reps = ctx.repeats(20)
        tb = np.median([median_time(lambda c=c: bim_match(c), reps) for c in mats])
        th = np.median([median_time(lambda c=c: hungarian(c), reps) for c in mats])
        gap = np.mean([objective(c, bim_match(c))[0] / objective(c, hungarian(c))[0] - 1
                       for c in mats])
        rows.append(BenchRow("pipeline", f"bim_K{k}", 1e3 * tb, "ms", baseline=1e3 * th,
                             ratio=tb / th, note=f"vs linear_sum_assignment; f1 gap "
                                                 f"{100 * gap:.2f} %",
                             extra={"f1_gap": float(gap)}))
    return rows


@register("pipeline")
def kalman_vs_filterpy(ctx: BenchContext) -> list[BenchRow]:
    """One predict + position update of 140 tracks: batched KalmanBank vs a loop of filterpy
    KalmanFilter objects (the reference) on the same inputs."""
    n, dt = 140, 0.1
    rng = np.random.default_rng(ctx.seed)
    x0 = rng.normal(0, 50, (n, 6))
    P0 = np.broadcast_to(np.eye(6) * 4.0, (n, 6, 6)).copy()
    z = rng.normal(0, 50, (n, 3))
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    bank = KalmanBank(ConstantVelocity(2.0))
    bank.add(x0, P0, np.zeros(n))
    idx = np.arange(n)
    state = {"t": 0.0}

    def batched():
        state["t"] += dt
        bank.update(idx, np.full(n, state["t"]), z, R)

    F = np.eye(6)
    F[:3, 3:] = dt * np.eye(3)
    Q = Q_discrete_white_noise(dim=2, dt=dt, var=4.0, block_size=3, order_by_dim=False)
    kfs = []
    for k in range(n):
        kf = KalmanFilter(dim_x=6, dim_z=3)
        kf.x, kf.P, kf.F, kf.Q, kf.H, kf.R = x0[k].copy(), P0[k].copy(), F, Q, H_POSITION, R[k]
        kfs.append(kf)

    def loop():
        for k, kf in enumerate(kfs):
            kf.predict()
            kf.update(z[k])

    reps = ctx.repeats(50)
    tb, tl = median_time(batched, reps), median_time(loop, max(3, reps // 5))
    return [BenchRow("pipeline", "kalman_batch_K140", 1e3 * tb, "ms", baseline=1e3 * tl,
                     ratio=tb / tl, note="vs 140 filterpy predict+update")]


@register("pipeline")
def imm_vs_kalman(ctx: BenchContext) -> list[BenchRow]:
    """The track filter alone, as the mapper drives it per epoch at K = 140 (bias states, 10 Hz):
    the predicted state of every track, a VD update of every track and a gated beacon update of
    a tenth of them; the default two-mode IMM bank against one CV KalmanBank."""
    n, dt, gate = 140, 0.1, 21.1
    rng = np.random.default_rng(ctx.seed)
    x0 = rng.normal(0, 50, (n, 6))
    P0 = np.broadcast_to(np.diag([4.0, 4, 4, 25, 25, 25]), (n, 6, 6)).copy()
    z = x0[:, :3] + rng.normal(0, 1, (n, 3))
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    beacons = np.arange(0, n, 10)
    idx = np.arange(n)

    def cycle(bank, state):
        state["t"] += dt
        t = state["t"]
        bank.predicted(idx, t)
        bank.update_gated(beacons, np.full(beacons.size, t - dt / 2), z[beacons], R[beacons],
                          H_BEACON_POSITION, gate, check=False)
        bank.update(idx, np.full(n, t), z, R, H_VD_BIASED, check=False)

    times = []
    for bank in (IMMBank(bias=GaussMarkovBias(300.0), max_lag=1.0),
                 KalmanBank(ConstantVelocity(2.0), bias=GaussMarkovBias(300.0), max_lag=1.0)):
        bank.add(x0, P0, np.zeros(n), bias_var=np.full((n, 3), 2.25))
        state = {"t": 0.0}
        times.append(median_time(lambda b=bank, s=state: cycle(b, s), ctx.repeats(50), 3))
    ti, tk = times
    return [BenchRow("pipeline", "imm_vs_kalman_K140", 1e3 * ti, "ms", baseline=1e3 * tk,
                     ratio=ti / tk, note="predicted + VD update + beacon update of 140 tracks: "
                                         "two-mode IMM vs one CV KalmanBank")]


@register("pipeline")
def bim_gaps(ctx: BenchContext) -> list[BenchRow]:
    """BIM variants and baselines: mean f1 gap to the optimum (1000 random 20 × 20, costs
    U[1, 10]), mean worst cost and f2; f1 + f2 gap to the brute-force optimum (200 random 6 × 6)."""
    n1 = 100 if ctx.quick else 1000
    n2 = 20 if ctx.quick else 200
    gaps = f1_gap_study(n_instances=n1, size=20, seed=ctx.seed)
    brute = brute_force_study(n_instances=n2, size=6, seed=ctx.seed + 1)
    rows = []
    for name, d in gaps.items():
        rows.append(BenchRow("pipeline", f"f1_gap_{name}", 100 * d["f1_gap"], "%",
                             note=f"worst {d['worst']:.3f}, f2 {d['f2']:.4f}", extra=d))
    for name, d in brute.items():
        rows.append(BenchRow("pipeline", f"f1f2_gap_{name}", 100 * d["mean_gap"], "%",
                             note=f"max {100 * d['max_gap']:.2f} % (6x6 brute force)", extra=d))
    return rows
