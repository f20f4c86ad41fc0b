"""Metrics of a closed-loop FDI run (``metrics.json``).

Per injected fault (times in seconds, relative to the fault's start, or to its
end for removals; ``null`` when it did not happen in the window):

``detection``            no-fault probability below 0.5
``isolation``            surface probability p_i above 0.9 (the paper's criterion)
``isolation_filtered``   second-stage output Pf_i = 1 (Sec. IX)
``declared``             the FDI's declaration (0.9 plus the dwell time)
``removed``              the FDI's removal of that surface's declaration after the
                         fault ended (below 0.05 plus the dwell; only for a fault that ended
                         in the run, up to the next fault's start)
``removal``              p_i below 0.05 after the fault ended (only for an isolated fault)
``removal_filtered``     Pf_i back to 0 (only after Pf_i reached 1)
``dhat_error_deg``       |deflection estimate - true deflection| 2 s after isolation [deg]
``wrong_isolation``      another surface's p_j above 0.9 during the window
``bank_max_deg``         largest |bank angle| during the fault [deg]
``altitude_loss_m``      largest altitude below the lower of the autopilot's
                         reference and the altitude at the fault's start, from
                         ``CONTROL_SETTLE`` after the start to the fault's end [m]
                         (0 when never below it; a climb ordered during the fault
                         is no loss)
``controlled``           the run flew through the fault's window with the bank
                         under ``BANK_LIMIT_DEG`` and the loss under ``ALTITUDE_LOSS_LIMIT``
``recovery_<name>``      RMS deviations from their mean of the roll and pitch angles and the
                         sideslip [deg] and of the altitude [m] over the ``RECOVERY_WINDOW``
                         after the fault's end (up to the next fault's start): what the
                         recovery and the excitation that shows it cost the flight
                         (:func:`recovery_disturbance`; null if the fault did not end in the run)

Run-wide: ``stop_reason`` (None, or why the run stopped early: ``"ground"``,
``"airspeed"``, ``"attitude"``, ``"non-finite"``); ``degraded_time`` [s], how long every
surface was declared failed (the allocator's degraded mode); ``false_alarm_time`` [s], the total time a fault was declared on a
surface whose declaration did not start during one of its own faults;
``state_rmse`` of the probability-weighted estimate and ``measurement_rmse``
of the raw sensors against the noiseless truth (deg/s for p q r, deg for
alpha beta), as in Fig. 9; ``disturbance``, the RMS roll, pitch [deg] and
altitude [m] deviations of the fault-free flight (what the excitation costs,
:func:`disturbance`).
"""
from __future__ import annotations

import math

import numpy as np


from .simulation import SimResult


#: Control-survival criteria of a fault (issue: bank < 60 deg, altitude loss < 30 m after the transient).
CONTROL_SETTLE = 5.0        # [s] transient after a fault's start not judged for altitude
BANK_LIMIT_DEG = 60.0       # [deg]
ALTITUDE_LOSS_LIMIT = 30.0  # [m]
#: Window after a fault's end over which :func:`recovery_disturbance` measures the flight [s].
RECOVERY_WINDOW = 3.0


def control_metrics(r: SimResult, start: float, end: float) -> dict:
    """Whether the aircraft stayed controlled through a fault over [start, end) [s]."""
    t = r.t
    win = (t >= start) & (t < end)
    late = win & (t >= start + CONTROL_SETTLE)
    bank = float(np.degrees(np.max(np.abs(r["phi"][win])))) if win.any() else 0.0
    k0 = int(np.searchsorted(t, start))
    h0 = -float(r["pd"][min(k0, len(t) - 1)])
    below = np.minimum(r["h_ref"][late], h0) + r["pd"][late]  # reference minus altitude (altitude = -pd)
    loss = max(0.0, float(np.max(below))) if below.size else 0.0
    flown = r.stopped is None or t[-1] >= end - 1e-9
    return {"bank_max_deg": round(bank, 3), "altitude_loss_m": round(loss, 3),
            "controlled": bool(flown and bank < BANK_LIMIT_DEG and loss < ALTITUDE_LOSS_LIMIT)}


def _first(t, mask, t0):
    idx = np.flatnonzero(mask)
    return None if idx.size == 0 else round(float(t[idx[0]] - t0), 4)


def fault_metrics(r: SimResult) -> list[dict]:
    t = r.t
    out = []
    faults = sorted(r.config.faults, key=lambda f: f.start)
    for n, f in enumerate(faults):
        i = f.index_in(r.surfaces)
        end = min(f.end, t[-1])
        nxt = min([g.start for g in faults if g.start >= f.end] + [t[-1] + 1])
        win = (t >= f.start) & (t < end)
        after = (t >= end) & (t < nxt)
        sp = r.fdi_surface_p[:, i]
        m = {"surface": f.surface, "kind": f.kind, "start": f.start, "end": None if math.isinf(f.end) else f.end}
        m["detection"] = _first(t, win & (r.fdi_p[:, 0] < 0.5), f.start)
        m["isolation"] = _first(t, win & (sp > 0.9), f.start)
        m["isolation_filtered"] = _first(t, win & (r.fdi_filtered[:, i + 1] > 0.5), f.start)
        dec = [e.t for e in r.events if e.surface == f.surface and e.kind == "declared" and f.start <= e.t < end]
        m["declared"] = round(dec[0] - f.start, 4) if dec else None
        ended = f.end <= t[-1]
        rem = [e.t for e in r.events if e.surface == f.surface and e.kind == "removed" and end <= e.t < nxt]
        m["removed"] = round(rem[0] - end, 4) if ended and rem else None
        m["removal"] = _first(t, after & (sp < 0.05), end) if ended and m["isolation"] is not None else None
        m["removal_filtered"] = (_first(t, after & (r.fdi_filtered[:, i + 1] < 0.5), end)
                                 if ended and m["isolation_filtered"] is not None else None)
        others = np.delete(r.fdi_surface_p, i, axis=1)
        m["wrong_isolation"] = bool(np.any(others[win] > 0.9))
        m["dhat_error_deg"] = None
        if m["isolation"] is not None:
            k = np.searchsorted(t, f.start + m["isolation"] + 2.0)
            if k < len(t) and t[k] < end:
                m["dhat_error_deg"] = round(math.degrees(abs(r.fdi_dhat[k, i] - r[f"true_{f.surface}"][k])), 4)
        m.update(control_metrics(r, f.start, f.end if math.isfinite(f.end) else t[-1] + r.config.Ts))
        m.update(recovery_disturbance(r, f.end, nxt))  # None each for a fault that did not end in the run
        out.append(m)
    return out


def false_alarm_time(r: SimResult) -> float:
    t, dec = r.t, r.fdi_declared
    dt = r.config.Ts
    total = 0.0
    for i, s in enumerate(r.surfaces):
        windows = [(f.start, f.end) for f in r.config.faults if f.surface == s]
        k = 0
        d = dec[:, i]
        while k < len(t):
            if d[k]:
                j = k
                while j < len(t) and d[j]:
                    j += 1
                started_in_fault = any(a <= t[k] <= b for a, b in windows)
                if not started_in_fault:
                    total += (j - k) * dt
                k = j
            else:
                k += 1
    return round(total, 4)


def estimate_rmse(r: SimResult) -> tuple[dict, dict]:
    """RMS errors [deg, deg/s] of the FDI's state estimate and of the measurement itself (None for a state
    the measurement set does not measure: alpha and beta of the vane-less set)."""
    names = ("p", "q", "r", "alpha", "beta")
    truth = np.column_stack([r[n] for n in names])
    est = {n: round(math.degrees(float(np.sqrt(np.mean((r.fdi_xhat[:, k] - truth[:, k]) ** 2)))), 4)
           for k, n in enumerate(names)}
    raw = {n: (round(math.degrees(float(np.sqrt(np.mean((r[f"y_{n}"] - truth[:, k]) ** 2)))), 4)
               if n in r.measurement else None) for k, n in enumerate(names)}
    return est, raw


#: Names of :func:`disturbance`'s entries.
DISTURBANCE = ("phi_deg", "theta_deg", "beta_deg", "altitude_m")


def disturbance(r: SimResult, settle: float = 5.0) -> dict:
    """What the excitation costs the flight while nothing has failed: RMS deviations from
    their mean of the roll and pitch angles and the sideslip [deg] (where a probed rudder
    shows) and of the altitude [m] over the
    fault-free part of the run after ``settle`` [s] (up to the first fault's start; the
    whole run when it has none).  None when that window is empty."""
    t = r.t
    t1 = min([f.start for f in r.config.faults] + [t[-1] + r.config.Ts])
    win = (t >= settle) & (t < t1)
    if not win.any():
        return {n: None for n in DISTURBANCE}
    return _rms_deviations(r, win)


def _rms_deviations(r: SimResult, win) -> dict:
    out = {}
    for name, x in (("phi_deg", np.degrees(r["phi"])), ("theta_deg", np.degrees(r["theta"])),
                    ("beta_deg", np.degrees(r["beta"])), ("altitude_m", -r["pd"])):
        w = x[win]
        out[name] = round(float(np.sqrt(np.mean((w - w.mean()) ** 2))), 4)
    return out


def recovery_disturbance(r: SimResult, end: float, next_start: float = math.inf) -> dict:
    """RMS deviations from their mean of the roll and pitch angles and the sideslip [deg] and of the
    altitude [m] over [end, end + RECOVERY_WINDOW) [s], cut at ``next_start`` and the run's end, as
    ``recovery_<name>``; None each when that window is empty."""
    t = r.t
    win = (t >= end) & (t < min(end + RECOVERY_WINDOW, next_start))
    if not win.any():
        return {f"recovery_{n}": None for n in DISTURBANCE}
    return {f"recovery_{n}": v for n, v in _rms_deviations(r, win).items()}


def metrics(r: SimResult, scenario_name: str = "") -> dict:
    """All metrics of a run with an FDI (see the module docstring)."""
    if r.fdi_p is None:
        return {"scenario": scenario_name, "fdi": False, "stopped": r.stopped, "stop_reason": r.stop_reason}
    est, raw = estimate_rmse(r)
    return {
        "scenario": scenario_name,
        "seed": r.config.seed,
        "duration": round(float(r.t[-1]), 4),
        "stopped": r.stopped,
        "stop_reason": r.stop_reason,
        "degraded_time": round(r.degraded_time, 4),
        "faults": fault_metrics(r),
        "false_alarm_time": false_alarm_time(r),
        "declarations": len([e for e in r.events if e.kind == "declared"]),
        "skipped_samples": r.skipped,
        "state_rmse": est,
        "measurement_rmse": raw,
        "disturbance": disturbance(r),
        "units": {"times": "s", "dhat_error_deg": "deg", "state_rmse": "deg/s (p q r), deg (alpha beta)",
                  "disturbance": "deg (phi theta), m (altitude)"},
    }
