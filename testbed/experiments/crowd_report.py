"""The crowd's report: the PNGs of a run and its table on the console.

- :func:`plot_accuracy`: the shares of eligible targets correctly, wrongly and not mapped over
  trial time (``mapping_accuracy.png``);
- :func:`plot_ranging`: the CDF of the D-ID-mapped tracks' absolute range error
  (``ranging_cdf.png``);
- :func:`plot_ec`: the EC queries' hit and disturbance rates, broadcast against DPI, with
  their CIs (``ec.png``);
- :func:`print_summary`: the headline figures per trial and overall;
- :func:`plot_against_targets`: with several N, mapping accuracy (all and seen) and IDF1
  against N with their 90 % CIs (``crowd_vs_targets.png``, ``crowd_vs_targets.csv``).

Each takes the scored trials (``.mapping``: :class:`~testbed.experiments.crowd_metrics
.MappingRow` lists) and the summary of :func:`testbed.experiments.crowd.summarise`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from testbed.io import atomic


def plot_accuracy(scored: Sequence, summary: dict, path: Path, bin_s: float = 1.0) -> None:
    """Shares of the eligible targets correctly, wrongly and not mapped, per ``bin_s`` s of trial
    time, pooled over the trials."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for s in scored for r in s.mapping]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=120)
    if rows:
        t = np.array([r.t for r in rows])
        b = np.floor(t / bin_s).astype(int)
        centres = (np.arange(b.max() + 1) + 0.5) * bin_s
        for verdict, colour in (("correct", "#0072B2"), ("wrong", "#D55E00"),
                                ("unmapped", "#999999")):
            hit = np.array([r.verdict == verdict for r in rows], float)
            n = np.bincount(b, minlength=centres.size)
            share = np.bincount(b, hit, minlength=centres.size) / np.maximum(n, 1)
            share[n == 0] = np.nan
            ax.plot(centres, share, color=colour, marker=".", label=verdict)
    acc = summary["mapping"]["accuracy"]
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("trial time (s)")
    ax.set_ylabel(f"share of eligible targets (per {bin_s:g} s)")
    ax.set_title(f"D-ID mapping, {summary['targets']} targets, {summary['trials']} trial(s), "
                 f"seed {summary['seed']}: accuracy {'—' if acc is None else f'{acc:.3f}'}",
                 fontsize=9)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    atomic.write_figure(fig, path)


def plot_ranging(scored: Sequence, summary: dict, path: Path) -> None:
    """CDF of |range error| of the D-ID-mapped tracks: all, and the correctly mapped ones."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for s in scored for r in s.mapping if r.holder >= 0]
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    xmax = 1.0
    for label, keep, colour in (("all D-ID-mapped", lambda r: True, "#D55E00"),
                                ("correctly mapped", lambda r: r.verdict == "correct",
                                 "#0072B2")):
        a = np.sort(np.abs([r.range_est - r.range_true for r in rows if keep(r)]))
        if a.size:
            ax.step(a, np.arange(1, a.size + 1) / a.size, where="post", color=colour,
                    label=f"{label} (p90 {np.percentile(a, 90):.2f} m, n {a.size})")
            xmax = max(xmax, float(np.percentile(a, 99)))
    ax.axhline(0.9, color="grey", lw=0.5)
    ax.set_xlim(0, 1.05 * xmax)  # to the 99th percentile: the tail of wrong holders is long
    ax.set_ylim(0, 1)
    ax.set_xlabel("absolute ranging error |r̂ − r| of the track holding the D-ID (m)")
    ax.set_ylabel("CDF")
    ax.set_title(f"Ranging error, {summary['targets']} targets, {summary['trials']} trial(s), "
                 f"seed {summary['seed']}", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="lower right", fontsize=8)
    else:  # no D-ID was ever held (e.g. a trial too short to map anyone)
        ax.text(0.5, 0.5, "no D-ID-mapped track", ha="center", transform=ax.transAxes)
    ax.grid(alpha=0.3)
    atomic.write_figure(fig, path)


METHOD_LABELS = {"dpi": "DPI (track mean)", "dpi_p": "DPI (P ≥ 0.1)",
                 "dpi_ad": "DPI + heard (mean)", "dpi_ad_p": "DPI + heard (P ≥ 0.1)"}
METHOD_COLOURS = ("#999999", "#0072B2", "#56B4E9", "#D55E00", "#E69F00")


def plot_ec(summary: dict, path: Path) -> None:
    """Hr and Dr of every EC query, broadcast against DPI, with their 90 % CIs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from testbed.experiments.crowd_ec import METHODS, QUERIES

    ec = summary["ec"]
    x = np.arange(len(QUERIES))
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), dpi=120)
    for ax, key, title in ((axes[0], "hit_rate", "hit rate Hr"),
                           (axes[1], "disturbance_rate", "disturbance rate Dr")):
        width = 0.8 / len(METHODS)
        for j, (m, colour) in enumerate(zip(METHODS, METHOD_COLOURS, strict=True)):
            y = np.array([np.nan if ec[q][m][key] is None else ec[q][m][key] for q in QUERIES])
            ci = [ec[q][m][f"{key}_ci90"] or [v, v] for q, v in zip(QUERIES, y, strict=True)]
            err = np.array([[v - c[0], c[1] - v] for v, c in zip(y, ci, strict=True)]).T
            ax.bar(x + (j - (len(METHODS) - 1) / 2) * width, y, width, yerr=np.nan_to_num(err),
                   color=colour, capsize=3, label=METHOD_LABELS.get(m, m))
        ax.set_xticks(x)
        ax.set_xticklabels([q.replace("_", "\n") for q in QUERIES], fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[1].legend(fontsize=8, loc="upper left")  # above the low Dr bars of DPI
    fig.suptitle(f"EC queries from pixels ({ec['radius_m']:g} m), {summary['targets']} "
                 f"targets, {summary['trials']} trial(s), rig {summary.get('rig', 'gimbal')}",
                 fontsize=9)
    fig.tight_layout()
    atomic.write_figure(fig, path)


def _fmt(v, spec: str = ".3f") -> str:
    return "—" if v is None else format(v, spec)


def print_summary(summary: dict, console) -> None:
    """A table of the headline figures, per trial and overall."""
    from rich.table import Table

    mot, mp = summary["mot"], summary["mapping"]
    table = Table(title=f"crowd: {summary['targets']} targets, {summary['trials']} trial(s), "
                        f"seed {summary['seed']} ({summary['scene']})")
    for col in ("trial", "IDF1", "IDSW", "MOTA", "IDF1 (D-ID)", "mapping acc.",
                "acc. (seen)", "D-ID switches", "GOSPA (m)"):
        table.add_column(col, justify="right")
    for idx, pt in summary["per_trial"].items():
        m = mot["p_id"][f"trial{idx}"]
        table.add_row(str(idx), _fmt(pt["idf1"]), str(m["num_switches"]), _fmt(m["mota"]),
                      _fmt(pt["idf1_d_id"]), _fmt(pt["mapping_accuracy"]),
                      _fmt(pt["mapping_accuracy_seen"]), str(pt["did_switches"]),
                      _fmt(pt["gospa_mean_m"], ".2f"))
    o, od = mot["p_id"]["OVERALL"], mot["d_id"]["OVERALL"]
    table.add_row("all", _fmt(o["idf1"]), str(o["num_switches"]), _fmt(o["mota"]),
                  _fmt(od["idf1"]), _fmt(mp["accuracy"]), _fmt(mp["accuracy_seen"]),
                  str(mp["did_switches"]), _fmt(summary["gospa"]["mean_m"], ".2f"))
    console.print(table)
    ci = summary.get("ci", {})
    if ci.get("mapping_accuracy") is not None:
        console.print("90 % CI over trials: " + "; ".join(
            f"{k} [{v[0]:.3f}, {v[1]:.3f}]" for k, v in ci.items()
            if isinstance(v, list)))
    causes = ", ".join(f"{k} {v}" for k, v in mp["wrong_causes"].items())
    ttf = mp["time_to_first_correct_s"]
    rng = mp["range_error_m"]["correct"]
    console.print(f"wrong mappings by cause: {causes}; unmapped share "
                  f"{_fmt(mp['unmapped_share'])}; first correct mapping p50 "
                  f"{_fmt(ttf['p50'], '.2f')} s, never for {mp['targets_never_correct']}/"
                  f"{mp['targets_eligible']} targets; ranging |error| of correct mappings p90 "
                  f"{_fmt(rng['p90'], '.2f')} m")
    ec = summary.get("ec", {}).get("approaching_behind", {})
    if ec.get("dpi", {}).get("hit_rate") is not None:
        b, d, dp = ec["broadcast"], ec["dpi"], ec.get("dpi_p", {})
        da, dap = ec.get("dpi_ad", {}), ec.get("dpi_ad_p", {})
        console.print(f"EC 'approaching behind me' within {summary['ec']['radius_m']:g} m: "
                      f"Hr broadcast {_fmt(b['hit_rate'])}, DPI {_fmt(d['hit_rate'])} "
                      f"(P ≥ 0.1: {_fmt(dp.get('hit_rate'))}; with the heard ones "
                      f"{_fmt(da.get('hit_rate'))} / {_fmt(dap.get('hit_rate'))}); Dr "
                      f"broadcast {_fmt(b['disturbance_rate'])}, DPI "
                      f"{_fmt(d['disturbance_rate'])} (P ≥ 0.1: "
                      f"{_fmt(dp.get('disturbance_rate'))}; with the heard ones "
                      f"{_fmt(da.get('disturbance_rate'))} / "
                      f"{_fmt(dap.get('disturbance_rate'))})")
    fm = summary["frame_ms"]
    console.print(f"{summary['frames']} frames, per frame: " + ", ".join(
        f"{k} {_fmt(v, '.1f')} ms" for k, v in fm.items()) + f"; wall {summary['wall_s']:.1f} s")


VS_TARGETS_COLUMNS = ["targets", "mapping_accuracy", "mapping_accuracy_lo", "mapping_accuracy_hi",
                      "mapping_accuracy_seen", "mapping_accuracy_seen_lo",
                      "mapping_accuracy_seen_hi", "idf1", "idf1_lo", "idf1_hi", "idf1_d_id",
                      "gospa_mean_m", "trials"]


def against_targets_rows(runs: dict[int, dict]) -> list[list]:
    """One row per N of the runs' summaries (``runs``: N → summary)."""
    rows = []
    for n in sorted(runs):
        s = runs[n]
        ci = s.get("ci", {})
        row = [n]
        for value, key in ((s["mapping"]["accuracy"], "mapping_accuracy"),
                           (s["mapping"]["accuracy_seen"], "mapping_accuracy_seen"),
                           (s["mot"]["p_id"]["OVERALL"]["idf1"], "idf1")):
            lo, hi = ci.get(key) or (None, None)
            row += [value, lo, hi]
        rows.append([*row, s["mot"]["d_id"]["OVERALL"]["idf1"], s["gospa"]["mean_m"],
                     s["trials"]])
    return rows


def plot_against_targets(runs: dict[int, dict], out: Path) -> None:
    """``crowd_vs_targets.png`` and ``.csv`` of the runs (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = against_targets_rows(runs)
    atomic.write_csv(Path(out) / "crowd_vs_targets.csv", VS_TARGETS_COLUMNS, rows, "{!r}")
    a = np.array([[np.nan if v is None else v for v in r] for r in rows], float)
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=120)
    for k, (label, colour) in enumerate((("mapping accuracy", "#999999"),
                                         ("mapping accuracy (seen)", "#0072B2"),
                                         ("IDF1 (P-ID)", "#D55E00"))):
        y, lo, hi = a[:, 1 + 3 * k], a[:, 2 + 3 * k], a[:, 3 + 3 * k]
        ax.errorbar(a[:, 0], y, yerr=[y - lo, hi - y], color=colour, marker="o", capsize=3,
                    label=label)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("targets N")
    ax.set_ylabel("share (90 % CI over trials)")
    first = runs[min(runs)]
    ax.set_title(f"Crowd, {first['trials']} trials per N, seed {first['seed']}", fontsize=9)
    ax.legend(loc="lower left", fontsize=8)
    ax.grid(alpha=0.3)
    atomic.write_figure(fig, Path(out) / "crowd_vs_targets.png")
