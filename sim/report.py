"""The paper-vs-emmae comparison table (``emmae table``), regenerated, never typed.

Every paper scenario is flown over the seeds of the built-in ``paper-seeds``
campaign (through the campaign engine); the table gives the median and the
worst over those seeds beside the paper's values.
"""
from __future__ import annotations

import re
import tempfile
from pathlib import Path

from .errors import SimulationError
from .paper import PAPER_RESULTS, TABLE_SCENARIOS

BEGIN, END = "<!-- emmae table: begin -->", "<!-- emmae table: end -->"


def _worst(d: dict) -> str:
    from .campaign.summary import fmt

    if d["never"]:
        return f"never ({d['never']}/{d['n']})"
    return fmt(d["worst"])


def table_from_results(df, seeds: tuple[int, int]) -> str:
    """Format the markdown table from a ``paper-seeds`` results table (a ``pandas.DataFrame``).

    Isolation and declaration medians count a fault never isolated as
    infinitely late (``never``); removal covers the runs in which the fault
    was isolated (for paper-ix: reached Pf_i = 1).
    """
    from .campaign.summary import describe, fmt

    n_seeds = seeds[1] - seeds[0] + 1
    lines = [f"| scenario | fault | paper isolation [s] | emmae isolation, median [s] | worst of {n_seeds} [s] | paper removal [s] "
             f"| emmae removal, median [s] | worst [s] | emmae declared, median [s] |",
             "|---|---|---|---|---|---|---|---|---|"]
    failed = df[df["error"].notna()]
    if len(failed):
        raise SimulationError(f"{len(failed)} runs of the table failed; first: {failed['error'].iloc[0]}")
    for name in TABLE_SCENARIOS:
        paper = PAPER_RESULTS[name]
        fig = paper["figure"]
        d = df[df["base"] == name]
        runs = d.drop_duplicates("run_id")
        fa = runs["false_alarm_time"]
        n_fa = int((fa > 0).sum())
        fa_text = (f"false-alarm time median {fa.median():.2f} s, worst {fa.max():.2f} s; "
                   f"false alarms in {n_fa}/{len(runs)} runs")
        faults = d[d["fault_index"].notna()]
        if faults.empty:
            lines.append(f"| {name} ({fig}) | none | false alarms: {paper.get('false_alarms', '-')} | {fa_text} "
                         f"| | | | | |")
            continue
        filtered = "isolation_filtered" in paper
        iso_col, rem_col = ("isolation_filtered", "removal_filtered") if filtered else ("isolation", "removal")
        for idx, g in faults.groupby("fault_index", sort=True):
            f = g.iloc[0]
            s = f["surface"]
            p_iso = (paper.get("isolation_filtered") if filtered else paper.get("isolation", {})).get(s, "-")
            p_rem = paper.get("removal", {}).get(s, "-")
            iso = describe(g[iso_col])
            rem = describe(g.loc[g[iso_col].notna(), rem_col])
            dec = describe(g["declared"])
            lines.append(f"| {name} ({fig}{', second stage' if filtered else ''}) | {s} {f['kind']} "
                         f"{f['start']:g}-{f['end']:g} s | {p_iso} | {fmt(iso['median'])} | {_worst(iso)} "
                         f"| {p_rem} | {fmt(rem['median'])} | {_worst(rem) if rem['n'] else '-'} | {fmt(dec['median'])} |")
        lines.append(f"| {name} | false-alarm time | | {fa_text} | | | | | |")
    return "\n".join(lines)


def _fly(name: str, jobs: int, out, progress):
    """Fly a built-in campaign (resumed in ``out`` when given, else in a temporary directory): (campaign, results)."""
    from .campaign import load_campaign, read_results, run_campaign

    camp = load_campaign(name)
    if out is None:
        with tempfile.TemporaryDirectory() as tmp:
            done = run_campaign(camp, tmp, workers=jobs, progress=progress)
            df = read_results(tmp)
    else:
        done = run_campaign(camp, out, workers=jobs, resume=True, progress=progress)
        df = read_results(out)
    if done.interrupted:
        raise KeyboardInterrupt
    return camp, df


def plants_comparison(jobs: int = 2, out=None, progress: bool | None = None) -> str:
    """Fly the ``plants`` campaign on ``jobs`` local workers and format :func:`plants_table`."""
    camp, df = _fly("plants", jobs, out, progress)
    return plants_table(df, camp.seeds)


def vtail_table(vtail, paper, seeds: tuple[int, int]) -> str:
    """The paper scenarios on the V-tail beside the paper aircraft, per FDI preset (markdown).

    ``vtail`` and ``paper`` are the results of the ``vtail-seeds`` and ``paper-seeds``
    campaigns; each row is one fault slot of a scenario (the V-tail flies the rudder's and
    the elevators' faults on its ruddervators), the medians and worst over the seeds, as
    :func:`table_from_results` counts them.
    """
    from .campaign.summary import describe, fmt

    n_seeds = seeds[1] - seeds[0] + 1
    for name, df in (("vtail-seeds", vtail), ("paper-seeds", paper)):
        failed = df[df["error"].notna()]
        if len(failed):
            raise SimulationError(f"{len(failed)} runs of {name} failed; first: {failed['error'].iloc[0]}")
    parts = []
    for preset, title in PRESET_TITLES:
        v, p = vtail[vtail["fdi.preset"] == preset], paper[paper["fdi.preset"] == preset]
        lines = [f"{title.split(' (')[0]}, V-tail beside the paper aircraft:", "",
                 f"| scenario | V-tail fault | isolation, median [s] | worst of {n_seeds} [s] | removal, median [s] "
                 f"| worst [s] | false declarations (runs) | paper aircraft's fault | isolation, median [s] "
                 f"| removal, median [s] |",
                 "|---|---|---|---|---|---|---|---|---|---|"]
        for name in TABLE_SCENARIOS:
            filtered = "isolation_filtered" in PAPER_RESULTS[name]
            iso_col, rem_col = ("isolation_filtered", "removal_filtered") if filtered else ("isolation", "removal")
            dv, dp = v[v["base"] == name], p[p["base"] == name]
            if dv.empty:
                continue
            runs = dv.drop_duplicates("run_id")
            fa = runs["false_alarm_time"]
            fa_text = f"{int((fa > 0).sum())}/{len(runs)}, worst {fa.max():.2f} s"
            fv, fp = dv[dv["fault_index"].notna()], dp[dp["fault_index"].notna()]
            if fv.empty:
                lines.append(f"| {name} | none | | | | | {fa_text} | | | |")
                continue
            for idx, g in fv.groupby("fault_index", sort=True):
                h = fp[fp["fault_index"] == idx]
                f, q = g.iloc[0], h.iloc[0]
                iso, rem = describe(g[iso_col]), describe(g.loc[g[iso_col].notna(), rem_col])
                p_iso, p_rem = describe(h[iso_col]), describe(h.loc[h[iso_col].notna(), rem_col])
                lines.append(f"| {name} | {f['surface']} {f['kind']} {f['start']:g}-{f['end']:g} s | {fmt(iso['median'])} "
                             f"| {_worst(iso)} | {fmt(rem['median'])} | {_worst(rem) if rem['n'] else '-'} "
                             f"| {fa_text if idx == fv['fault_index'].min() else ''} "
                             f"| {q['surface']} {q['kind']} | {fmt(p_iso['median'])} | {fmt(p_rem['median'])} |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def vtail_comparison(jobs: int = 2, out=None, paper_out=None, progress: bool | None = None) -> str:
    """Fly (or resume) ``vtail-seeds`` in ``out`` and ``paper-seeds`` in ``paper_out`` and format
    :func:`vtail_table`."""
    camp, vt = _fly("vtail-seeds", jobs, out, progress)
    _, pa = _fly("paper-seeds", jobs, paper_out, progress)
    return vtail_table(vt, pa, camp.seeds)


def comparison_table(jobs: int = 2, out=None, progress: bool | None = None) -> str:
    """Fly the ``paper-seeds`` campaign on ``jobs`` local workers and format the markdown table.

    Parameters
    ----------
    jobs : int
        Worker processes.
    out : str or Path, optional
        Campaign directory to keep (and resume) the runs in; a temporary one by default.
    """
    camp, df = _fly("paper-seeds", jobs, out, progress)
    return tables_by_preset(df, camp.seeds)


#: The FDI configurations of the ``paper-seeds`` campaign (its ``fdi.preset`` axis), with their titles.
PRESET_TITLES = (("paper", "The paper's FDI configuration (`FdiSettings.paper()`, `[fdi] preset = \"paper\"`)"),
                 ("default", "emmae's default FDI (sensor-matched Rv, second-fault release) on the same runs"))


def tables_by_preset(df, seeds: tuple[int, int]) -> str:
    """One :func:`table_from_results` table per FDI preset of the results, titled."""
    col = "fdi.preset"
    if col not in df.columns:
        return table_from_results(df, seeds)
    parts = []
    for preset, title in PRESET_TITLES:
        d = df[df[col] == preset]
        if len(d):
            parts.append(f"{title}:\n\n{table_from_results(d, seeds)}")
    return "\n\n".join(parts)


def _fault_label(row) -> str:
    if row["kind"] == "hardover":
        return f"{row['surface']} hardover {'+' if row.get('faults.0.direction', 1) > 0 else '-'}"
    return f"{row['surface']} {row.get('faults.0.value_deg', float('nan')):+g} deg"


#: The columns of the ``control`` campaign's results that :func:`envelope_table` reads.
ENVELOPE_COLUMNS = ("simulation.speed", "simulation.reconfigure", "simulation.turbulence", "surface", "controlled",
                    "bank_max_deg", "stop_reason", "altitude_loss_m")


def envelope_table(df) -> str:
    """Where the aircraft stays controlled through a stuck surface: from the ``control``
    campaign's results, a table per reconfiguration setting, a row per surface, a column per
    airspeed; each cell counts the faults (locks and hardovers, calm and turbulent) flown
    controlled (:func:`emmae.sim.metrics.control_metrics`) and names the worst one that was not."""
    ok = df[df["error"].isna() & df["fault_index"].notna()]
    speeds = sorted(ok["simulation.speed"].unique())
    parts = []
    for reconf in sorted(ok["simulation.reconfigure"].unique()):
        d = ok[ok["simulation.reconfigure"] == reconf]
        head = ["surface"] + [f"{v:g} m/s" for v in speeds]
        lines = [f"Reconfiguration {'on' if reconf else 'off'}:", "", "| " + " | ".join(head) + " |",
                 "|" + "---|" * len(head)]
        for surface in sorted(d["surface"].unique()):
            cells = [surface]
            for v in speeds:
                g = d[(d["surface"] == surface) & (d["simulation.speed"] == v)]
                good = g["controlled"].fillna(False).astype(bool)
                cell = f"{int(good.sum())}/{len(g)}"
                bad = g[~good.to_numpy()]
                if len(bad):
                    w = bad.sort_values("bank_max_deg", ascending=False).iloc[0]
                    why = (f"stopped: {w['stop_reason']}" if isinstance(w["stop_reason"], str) else
                           f"bank {w['bank_max_deg']:.0f} deg, loss {w['altitude_loss_m']:.0f} m")
                    cell += f" (worst: {_fault_label(w)}, {w['simulation.turbulence']}, {why})"
                cells.append(cell)
            lines.append("| " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def update_block(path, name: str, text: str) -> None:
    """Replace the block between ``<!-- emmae NAME: begin -->`` and ``<!-- emmae NAME: end -->``
    in a file (appended when the markers are missing)."""
    begin, end = f"<!-- emmae {name}: begin -->", f"<!-- emmae {name}: end -->"
    path = Path(path)
    doc = path.read_text()
    block = f"{begin}\n{text}\n{end}"
    if begin in doc and end in doc:
        doc = re.sub(re.escape(begin) + r".*?" + re.escape(end), lambda _: block, doc, flags=re.S)
    else:
        doc = doc.rstrip() + "\n\n" + block + "\n"
    path.write_text(doc)


def update_readme(path, table: str) -> None:
    """Replace the paper-vs-emmae table in a README."""
    update_block(path, "table", table)



#: Truth-plant configurations of the ``plants`` campaign: (label, simulation.plant, simulation.turbulence_model).
PLANT_RUNS = (("emmae", "emmae", "emmae"), ("JSBSim", "jsbsim", "emmae"), ("JSBSim, its turbulence", "jsbsim", "jsbsim"))


def _plant_label(df):
    """The :data:`PLANT_RUNS` label of each row of a ``plants`` results table."""
    plant = df["simulation.plant"]
    model = df["simulation.turbulence_model"] if "simulation.turbulence_model" in df else None
    model = model.fillna("emmae") if model is not None else plant.map(lambda _: "emmae")
    labels = {(p, m): label for label, p, m in PLANT_RUNS}
    return [labels[(p, m)] for p, m in zip(plant, model)]


def plants_table(df, seeds: tuple[int, int]) -> str:
    """The ``plants`` campaign side by side: each paper fault's isolation on both truth plants.

    Per fault and plant configuration (:data:`PLANT_RUNS`): the median and the worst over the
    seeds (a fault never isolated counts as infinitely late, as in :func:`table_from_results`);
    and the median and the largest over seeds of the paired difference |t_JSBSim - t_emmae|
    [s], over the seeds where both isolated the fault, in emmae's wind (a
    seed gives both plants the same sensor noise and the same gusts; JSBSim's own turbulence is
    another wind, not paired).  Per scenario: false-alarm time on each.
    """
    from .campaign.summary import describe, fmt

    failed = df[df["error"].notna()]
    if len(failed):
        raise SimulationError(f"{len(failed)} runs of the plants table failed; first: {failed['error'].iloc[0]}")
    df = df.assign(plant_run=_plant_label(df))
    labels = [label for label, _, _ in PLANT_RUNS]
    n = seeds[1] - seeds[0] + 1
    head = " | ".join(f"{label} [s]" for label in labels)
    lines = [f"| scenario | fault | isolation median: {head} | worst of {n}: {head} "
             f"| paired difference, absolute, JSBSim vs emmae, median / worst [s] |",
             "|---|---|" + "---|" * (2 * len(labels) + 1)]
    lines[0] = lines[0].replace(f"median: {labels[0]} [s] | ", f"median, {labels[0]} [s] | ")
    for name in TABLE_SCENARIOS:
        d = df[df["base"] == name]
        if d.empty:
            continue
        filtered = "isolation_filtered" in PAPER_RESULTS[name]
        iso_col = "isolation_filtered" if filtered else "isolation"
        faults = d[d["fault_index"].notna()]
        for idx, g in faults.groupby("fault_index", sort=True):
            f = g.iloc[0]
            by = {label: g[g["plant_run"] == label].set_index("seed") for label in labels}
            iso = {label: describe(by[label][iso_col]) if len(by[label]) else None for label in labels}
            med = " | ".join(fmt(iso[x]["median"]) if iso[x] else "-" for x in labels)
            worst = " | ".join(_worst(iso[x]) if iso[x] else "-" for x in labels)
            a, b = by[labels[0]][iso_col].dropna(), by[labels[1]][iso_col].dropna()
            both = a.index.intersection(b.index)
            diff = (b.loc[both] - a.loc[both]).abs()
            lines.append(f"| {name}{' (second stage)' if filtered else ''} | {f['surface']} {f['kind']} "
                         f"{f['start']:g}-{f['end']:g} s | {med} | {worst} "
                         f"| {f'{fmt(float(diff.median()))} / {fmt(float(diff.max()))}' if len(diff) else '-'} |")
        runs = d.drop_duplicates("run_id")
        fa = []
        for label in labels:
            r = runs[runs["plant_run"] == label]["false_alarm_time"]
            if len(r):
                fa.append(f"{label}: median {r.median():.2f} s, worst {r.max():.2f} s, "
                          f"in {int((r > 0).sum())}/{len(r)} runs")
        lines.append(f"| {name} | false-alarm time | {'; '.join(fa)} |" + " |" * (2 * len(labels)))
    return "\n".join(lines)
