"""Statistics of a campaign's results table: ``summary.md``, ``summary.json`` and figures.

:func:`statistics` is a pure function of the table (a ``pandas.DataFrame``
with the columns of ``results.parquet``).  Quantiles are order statistics
(the smallest value at or below which at least the share q of the faults
lie; numpy's ``inverted_cdf``), and a fault never isolated counts as
isolated infinitely late: a median of ``never`` means fewer than half the
faults were isolated.  Removal statistics cover the faults that were
isolated and ended inside the run; one not removed counts as infinitely
late.  False-alarm seconds per flight hour: the runs' ``false_alarm_time``
summed over the summed flight time (each run once).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..metrics import DISTURBANCE

WITHIN = (1.0, 2.0, 3.0)


def order_stat(values, q: float) -> float:
    """The q-quantile of ``values`` as an order statistic (``inf`` allowed); NaN for no values."""
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        return math.nan
    return float(v[max(0, math.ceil(q * v.size) - 1)])


def _late(series) -> np.ndarray:
    """Times [s] with missing ones (never happened) as +inf."""
    return np.where(series.isna().to_numpy(), np.inf, series.to_numpy(dtype=float, na_value=np.nan))


def describe(series) -> dict:
    """Median, p90 and worst of event times with missing ones counted as never; and how many are missing."""
    late = _late(series)
    return {"n": int(late.size), "median": order_stat(late, 0.5), "p90": order_stat(late, 0.9),
            "worst": float(late.max()) if late.size else math.nan, "never": int(np.isinf(late).sum())}


def _false_alarms(runs) -> dict:
    hours = float(runs["duration"].sum()) / 3600.0
    fa = float(runs["false_alarm_time"].sum())
    return {"runs": int(len(runs)), "flight_hours": round(hours, 4),
            "false_alarm_s_per_hour": fa / hours if hours > 0 else math.nan,
            "runs_with_false_alarm": int((runs["false_alarm_time"] > 0).sum()),
            "false_alarm_time_worst": float(runs["false_alarm_time"].max()) if len(runs) else math.nan}


def _rms_medians(rows, prefix: str) -> dict:
    """Median over ``rows`` of the RMS roll, pitch, sideslip [deg] and altitude [m] deviations in the columns
    ``<prefix>_<name>``: ``disturbance`` (the fault-free flight, over runs) or ``recovery`` (the seconds
    after a fault's end, over the faults that ended: :func:`emmae.sim.metrics.recovery_disturbance`)."""
    out = {}
    for n in DISTURBANCE:
        c = f"{prefix}_{n}"
        v = rows[c].dropna().to_numpy(dtype=float) if c in rows else np.zeros(0)
        out[c] = float(np.median(v)) if v.size else math.nan
    return out


def _control(g, n: int) -> dict:
    """Share of the faults through which the aircraft stayed controlled, worst bank [deg] and
    altitude loss [m] (a run that failed or lacks the columns counts as not controlled)."""
    if "controlled" not in g or n == 0:
        return {"controlled": math.nan, "bank_max_worst": math.nan, "altitude_loss_worst": math.nan}
    ok = g["controlled"].fillna(False).astype(bool)
    return {"controlled": float(ok.sum() / n),
            "bank_max_worst": float(g["bank_max_deg"].max()) if g["bank_max_deg"].notna().any() else math.nan,
            "altitude_loss_worst": float(g["altitude_loss_m"].max()) if g["altitude_loss_m"].notna().any() else math.nan}


def statistics(df, by=("surface", "kind"), clean_by=None) -> list[dict]:
    """Per group of injected faults (default: per surface and fault kind), and for the runs without faults.

    Parameters
    ----------
    df : pandas.DataFrame
        The results table (``results.parquet``): a row per (run, fault), runs
        without faults or that failed as one row with ``fault_index`` null.
    by : tuple of str
        Columns to group the fault rows by.
    clean_by : list of str, optional
        Columns to group the runs without faults by (default: the ``by``
        columns other than surface and kind).

    Returns
    -------
    list of dict
        Per group: the ``by`` values, ``N`` faults, ``isolation_median``,
        ``isolation_p90``, ``isolation_max`` [s] (``inf`` if one was never
        isolated), ``isolation_max_isolated`` [s] (worst of those isolated),
        ``isolated_within_1s`` / ``2s`` / ``3s`` (shares of N),
        ``never_isolated``, ``wrong_isolations`` (faults during which another
        surface's p_j passed 0.9), ``declared_median``, ``declared_p90`` [s]
        and ``never_declared`` (the FDI's declaration, p_i above 0.9 for the
        dwell: a fault whose p_i passes 0.9 only in moments is isolated but
        never declared; None without a ``declared`` column), ``removal_n``, ``removal_median``,
        ``removal_p90`` [s], ``runs``, ``flight_hours`` [h],
        ``false_alarm_s_per_hour`` [s/h], ``runs_with_false_alarm``,
        ``false_alarm_time_worst`` [s], ``recovery_<name>`` (median over the faults that ended of
        :func:`emmae.sim.metrics.recovery_disturbance`'s entries), ``controlled`` (share of N that stayed
        controlled, :func:`emmae.sim.metrics.control_metrics`), ``bank_max_worst``
        [deg], ``altitude_loss_worst`` [m], ``disturbance_<name>`` (median over
        the runs of :func:`emmae.sim.metrics.disturbance`'s entries).  Fault-free runs form groups (by the
        ``by`` columns other than surface and kind) with ``surface`` and
        ``kind`` "none" and N = 0.
    """
    ok = df[df["error"].isna()]
    faults = ok[ok["fault_index"].notna()]
    out = []
    for key, g in faults.groupby(list(by), sort=True, dropna=False):
        key = key if isinstance(key, tuple) else (key,)
        iso = describe(g["isolation"])
        isolated = g["isolation"].dropna().to_numpy(dtype=float)
        ended = g["end"].notna() & (g["end"] <= g["duration"] + 1e-9) & g["isolation"].notna()
        rem = describe(g.loc[ended, "removal"])
        row = dict(zip(by, key))
        row.update({"N": iso["n"], "isolation_median": iso["median"], "isolation_p90": iso["p90"],
                    "isolation_max": iso["worst"],
                    "isolation_max_isolated": float(isolated.max()) if isolated.size else math.nan})
        for t in WITHIN:
            row[f"isolated_within_{t:g}s"] = float((isolated <= t).sum() / iso["n"])
        row.update({"never_isolated": iso["never"], "wrong_isolations": int(g["wrong_isolation"].fillna(False).sum()),
                    "removal_n": rem["n"], "removal_median": rem["median"], "removal_p90": rem["p90"]})
        if "declared" in g:
            dec = describe(g["declared"])
            row.update({"declared_median": dec["median"], "declared_p90": dec["p90"], "never_declared": dec["never"]})
        else:  # a table written before declarations were kept
            row.update({"declared_median": math.nan, "declared_p90": math.nan, "never_declared": None})
        row.update(_control(g, iso["n"]))
        row.update(_rms_medians(g, "recovery"))
        row.update(_false_alarms(g.drop_duplicates("run_id")))
        row.update(_rms_medians(g.drop_duplicates("run_id"), "disturbance"))
        out.append(row)
    clean = ok[ok["fault_index"].isna()]
    extra = list(clean_by) if clean_by is not None else [b for b in by if b not in ("surface", "kind")]
    groups = clean.groupby(extra, sort=True, dropna=False) if extra and len(clean) else [((), clean)]
    for key, g in groups:
        if not len(g):
            continue
        key = key if isinstance(key, tuple) else (key,)
        row = {b: "none" for b in by if b in ("surface", "kind")}
        row.update(dict(zip(extra, key)))
        row.update({"N": 0})
        row.update(_false_alarms(g))
        out.append(row)
    return out


def overview(df) -> dict:
    """Run counts: runs, failed runs (with their first error), flight hours of the runs that finished."""
    runs = df.drop_duplicates("run_id")
    failed = runs[runs["error"].notna()]
    ok = runs[runs["error"].isna()]
    return {"runs": int(len(runs)), "failed": int(len(failed)),
            "first_error": None if failed.empty else str(failed["error"].iloc[0]),
            "stopped_early": int(ok["stopped"].notna().sum()),
            "flight_hours": round(float(ok["duration"].sum()) / 3600.0, 4)}


def _json(v):
    if isinstance(v, float):
        return None if not math.isfinite(v) else round(v, 4)
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return _json(float(v))
    return v


def _key(v) -> str:
    """A group key for a table: ``-`` where the axis was not set (a grid without it)."""
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)


def fmt(v, digits: int = 2) -> str:
    """A time [s] for a table: ``never`` for +inf, ``-`` for none."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "never"
    return f"{v:.{digits}f}"


def _group_by(df) -> tuple:
    return ("base", "surface", "kind") if df["base"].nunique() > 1 else ("surface", "kind")


def markdown(meta: dict, info: dict, stats: list[dict], by: tuple, figures: list[str]) -> str:
    lines = [f"# Campaign {meta.get('name', '')}", "", meta.get("description", ""), "",
             f"{info['runs']} runs of {meta.get('runs', '?')} ({info['failed']} failed, {info['stopped_early']} stopped "
             f"early), {info['flight_hours']:.2f} flight hours.  Times in seconds after the fault's start (removal: "
             "after its end); a fault never isolated counts as infinitely late (`never`); quantiles are order "
             "statistics; the RMS deviations are the fault-free flight's before the first fault and, after its "
             "end, those of the 3 s after each fault; `decl` is the FDI's declaration (p_i above 0.9 for the "
             "dwell), which a fault whose p_i passes 0.9 only in moments never reaches.", ""]
    if info["first_error"]:
        lines += [f"First error: `{info['first_error']}`", ""]
    faulty = [s for s in stats if s["N"] > 0]
    clean = [s for s in stats if s["N"] == 0]
    if faulty:
        head = list(by) + ["N", "iso median", "iso p90", "iso max", "<= 1 s", "<= 2 s", "<= 3 s", "never",
                           "decl median", "never declared", "wrong iso", "removal median", "removal p90",
                           "false alarm [s/h]", "runs with false alarm",
                           "roll / pitch / sideslip RMS [deg]", "altitude RMS [m]",
                           "after its end: roll / pitch / sideslip RMS [deg]", "controlled", "worst bank [deg]",
                           "worst altitude loss [m]"]
        lines += ["Injected faults (a row per surface and fault kind):", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in faulty:
            cells = [_key(s[b]) for b in by] + [str(s["N"]), fmt(s["isolation_median"]), fmt(s["isolation_p90"]),
                                               fmt(s["isolation_max"])]
            cells += [f"{100 * s[f'isolated_within_{t:g}s']:.0f} %" for t in WITHIN]
            cells += [str(s["never_isolated"]), fmt(s["declared_median"]),
                      "-" if s["never_declared"] is None else str(s["never_declared"]),
                      str(s["wrong_isolations"]), fmt(s["removal_median"]),
                      fmt(s["removal_p90"]), fmt(s["false_alarm_s_per_hour"], 1),
                      f"{s['runs_with_false_alarm']}/{s['runs']}",
                      f"{fmt(s['disturbance_phi_deg'])} / {fmt(s['disturbance_theta_deg'])} / "
                      f"{fmt(s['disturbance_beta_deg'])}",
                      fmt(s["disturbance_altitude_m"]),
                      f"{fmt(s['recovery_phi_deg'])} / {fmt(s['recovery_theta_deg'])} / {fmt(s['recovery_beta_deg'])}",
                      "-" if s["controlled"] != s["controlled"] else f"{100 * s['controlled']:.0f} %",
                      fmt(s["bank_max_worst"], 1), fmt(s["altitude_loss_worst"], 1)]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    if clean:
        keys = [k for k in clean[0] if k not in ("surface", "kind", "N", "runs", "flight_hours", "false_alarm_s_per_hour",
                                                 "runs_with_false_alarm", "false_alarm_time_worst")]
        head = keys + ["runs", "flight hours", "false alarm [s/h]", "runs with false alarm", "worst run [s]"]
        lines += ["Runs without faults:", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for s in clean:
            cells = [str(s[k]) for k in keys] + [str(s["runs"]), f"{s['flight_hours']:.2f}",
                                                 fmt(s["false_alarm_s_per_hour"], 1),
                                                 f"{s['runs_with_false_alarm']}/{s['runs']}",
                                                 fmt(s["false_alarm_time_worst"])]
            lines.append("| " + " | ".join(cells) + " |")
    if figures:
        lines += ["", "Figures: " + ", ".join(f"`{f}`" for f in figures)]
    return "\n".join(lines) + "\n"


def figures(df, out: Path, axes: list[str]) -> list[str]:
    """Isolation-time CDF per surface, heat map over the first two grid axes, false-alarm time per seed."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    written = []
    axes = list(axes)
    ok = df[df["error"].isna()]
    faults = ok[ok["fault_index"].notna()]
    if len(faults):
        fig, ax = plt.subplots(figsize=(6, 4))
        for s, g in faults.groupby("surface"):
            t = np.sort(g["isolation"].dropna().to_numpy(dtype=float))
            ax.step(np.r_[0.0, t], np.arange(t.size + 1) / len(g), where="post", label=f"{s} (N={len(g)})")
        ax.set_xlabel("isolation time after the fault's start [s]")
        ax.set_ylabel("share of faults isolated")
        ax.set_ylim(0, 1.02)
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "isolation_cdf.png", dpi=110)
        plt.close(fig)
        written.append("isolation_cdf.png")
        varying = [a for a in axes if a in faults and faults[a].nunique() > 1]
        if len(varying) >= 2:
            a, b = varying[:2]
            med = faults.assign(_t=_late(faults["isolation"])).groupby([a, b])["_t"].median().unstack(b)
            val = med.to_numpy(dtype=float)
            fig, ax = plt.subplots(figsize=(1.2 + 0.9 * val.shape[1], 1.2 + 0.5 * val.shape[0]))
            shown = np.where(np.isinf(val), np.nan, val)
            im = ax.imshow(shown, aspect="auto", cmap="viridis")
            for i in range(val.shape[0]):
                for j in range(val.shape[1]):
                    ax.text(j, i, fmt(val[i, j], 1), ha="center", va="center", fontsize=7,
                            color="w" if not np.isfinite(val[i, j]) or val[i, j] < np.nanmax(shown) / 2 else "k")
            ax.set_xticks(range(val.shape[1]), [str(c) for c in med.columns], rotation=45, fontsize=7)
            ax.set_yticks(range(val.shape[0]), [str(r) for r in med.index], fontsize=7)
            ax.set_xlabel(b)
            ax.set_ylabel(a)
            fig.colorbar(im, ax=ax, label="median isolation time [s]")
            fig.tight_layout()
            fig.savefig(out / "isolation_heatmap.png", dpi=110)
            plt.close(fig)
            written.append("isolation_heatmap.png")
    runs = ok.drop_duplicates("run_id")
    if len(runs):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        split = next((a for a in ["base"] + list(axes) if a in runs and 1 < runs[a].nunique() <= 8), None)
        for label, g in (runs.groupby(split) if split else [(None, runs)]):
            ax.plot(g["seed"], g["false_alarm_time"], "o", alpha=0.6, ms=4,
                    label=None if split is None else f"{split} = {label}")
        if split:
            ax.legend(fontsize=7)
        ax.set_xlabel("seed")
        ax.set_ylabel("false-alarm time per run [s]")
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(out / "false_alarm_per_seed.png", dpi=110)
        plt.close(fig)
        written.append("false_alarm_per_seed.png")
    return written


#: Columns every campaign's results table has (:func:`read_results` checks them).
RESULT_COLUMNS = ("run_id", "base", "error", "fault_index")


def read_results(out, columns=()):
    """The results table of a campaign directory as a ``pandas.DataFrame``.

    Raises
    ------
    CampaignError
        No ``results.parquet``, one that cannot be read, or one without the columns every
        campaign's table has (:data:`RESULT_COLUMNS`) and ``columns``.
    """
    import pandas as pd

    from ..errors import CampaignError

    path = Path(out) / "results.parquet"
    if not path.is_file():
        raise CampaignError(f"{out}: no results.parquet (not a campaign directory?)")
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # pyarrow's ArrowInvalid, OSError ... on a truncated or foreign file
        raise CampaignError(f"{path}: not a readable results table ({type(exc).__name__}: {exc})") from None
    missing = [c for c in (*RESULT_COLUMNS, *columns) if c not in df.columns]
    if missing:
        raise CampaignError(f"{path}: not the results of this kind of campaign, no column {', '.join(missing)}")
    return df


def read_meta(out) -> dict:
    """``campaign.json`` of a campaign directory ({} when there is none).

    Raises
    ------
    CampaignError
        A file that is not a JSON object.
    """
    from ..errors import CampaignError

    path = Path(out) / "campaign.json"
    if not path.is_file():
        return {}
    try:
        meta = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise CampaignError(f"{path}: not JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise CampaignError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    return meta


def write_summary(out, with_figures: bool = True) -> dict:
    """Rebuild ``summary.md``, ``summary.json`` and the figures of a campaign directory from its results."""
    out = Path(out)
    df = read_results(out)
    meta = read_meta(out)
    by = tuple(meta["summary_by"]) if meta.get("summary_by") else (_group_by(df) if len(df) else ("surface", "kind"))
    clean = df[df["fault_index"].isna() & df["error"].isna()] if len(df) else df
    clean_by = [a for a in ["base"] + meta.get("axes", []) if a in clean and clean[a].nunique(dropna=False) > 1]
    stats = statistics(df, by, clean_by) if len(df) else []
    info = overview(df) if len(df) else {"runs": 0, "failed": 0, "first_error": None, "stopped_early": 0,
                                         "flight_hours": 0.0}
    figs = figures(df, out, meta.get("axes", [])) if with_figures and len(df) else []
    summary = {"campaign": meta.get("name"), **info, "group_by": list(by),
               "groups": [{k: _json(v) for k, v in s.items()} for s in stats], "figures": figs}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(markdown(meta, info, stats, by, figs))
    return summary
