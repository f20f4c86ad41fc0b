"""Tuning and logic settings of the EMMAE FDI system, in one place."""
from __future__ import annotations

from dataclasses import dataclass, field

from emmae.models.units import DEG


@dataclass
class FdiSettings:
    """Every number the FDI uses.  Defaults follow Sec. VI.A where the paper gives one.

    Filter tuning
    -------------
    Ts : float
        Sampling period [s] (not given in the paper; 100 Hz).
    Rw : tuple of 5 float
        Process noise intensity of p, q, r [rad^2/s^3] and alpha, beta
        [rad^2/s] (Sec. VI.A: 0.002 I5); each step adds Q = Rw Ts.  The paper
        gives Rw without its sampling period.  Read per step at 100 Hz, the
        filters absorb a 1 deg surface error into their process noise and
        isolation takes tens of seconds; read as an intensity, the paper's
        isolation times are reproduced (README table).  Set ``Rw`` to
        ``0.002 / Ts`` for the per-step reading.
    q_delta : float
        Process noise intensity of each estimated deflection [rad^2/s]
        (not given; 1e-4, a random walk of about 0.6 deg per sqrt(s)).
    Rv : tuple of 5 float
        Measurement noise variance used by the filters (Sec. VI.A:
        diag(0.1 I3, 0.02 I2)).
    floor : float
        Probability floor (Sec. VI.A: 0.001).
    P0_state, P0_delta : float
        Initial covariance of the states and of the deflection states.

    Declaration (Sec. VI.A; dwell times not given)
    -----------
    declare_threshold, declare_dwell : a fault is declared when p_i > 0.9 for 0.5 s.
    remove_threshold, remove_dwell : it is removed when p_i < 0.05 for 0.5 s.

    Robustness
    ----------
    V_min : float
        Samples with a measured airspeed below this [m/s] are skipped (the
        model's p~ = b p / (2 V) is meaningless near zero airspeed).
    max_gap : float
        Skipped or missing samples are bridged by one prediction over the gap
        up to this long [s]; a longer gap re-initializes the filter states
        from the next valid measurement (probabilities are kept).
    """

    Ts: float = 0.01
    Rw: tuple = (0.002, 0.002, 0.002, 0.002, 0.002)
    q_delta: float = 1e-4
    Rv: tuple = (0.1, 0.1, 0.1, 0.02, 0.02)
    floor: float = 0.001
    P0_state: float = 0.01
    P0_delta: float = (5 * DEG) ** 2
    declare_threshold: float = 0.9
    declare_dwell: float = 0.5
    remove_threshold: float = 0.05
    remove_dwell: float = 0.5
    V_min: float = 10.0
    max_gap: float = 0.1
    supervisor: "SupervisorSettings" = field(default_factory=lambda: SupervisorSettings())
    second_stage: "SecondStageSettings" = field(default_factory=lambda: SecondStageSettings())
    second_fault: bool = True

    def validate(self) -> None:
        from .errors import FdiSettingsError

        checks = [
            ("Ts", self.Ts > 0), ("q_delta", self.q_delta > 0), ("floor", 0 < self.floor < 1.0 / 7),
            ("Rw", len(self.Rw) == 5 and all(v > 0 for v in self.Rw)),
            ("Rv", len(self.Rv) == 5 and all(v > 0 for v in self.Rv)),
            ("declare_threshold", self.remove_threshold < self.declare_threshold < 1),
            ("declare_dwell", self.declare_dwell >= 0), ("remove_dwell", self.remove_dwell >= 0),
            ("V_min", self.V_min > 0), ("max_gap", self.max_gap >= self.Ts),
            ("P0_state", self.P0_state > 0), ("P0_delta", self.P0_delta > 0),
        ]
        for name, ok in checks:
            if not ok:
                raise FdiSettingsError(f"FDI setting {name} is out of range: {getattr(self, name)!r}")
        self.supervisor.validate()
        self.second_stage.validate()


@dataclass
class SupervisorSettings:
    """Active supervisor, Sec. VII.A.

    enabled : superimpose excitation on suspected surfaces.
    trigger : excitation starts when p_i > 5 % for ``trigger_dwell`` [s] ...
    release_dwell : ... and stops when p_i < 5 % again for this long [s].
    base_deg, gain_deg : amplitude {base + gain (1 - p_i)} [deg] (paper: 1 + 3 (1 - p_i)).
    frequency : [Hz] (paper: 1 Hz, the same signal on every surface).
    """

    enabled: bool = False
    trigger: float = 0.05
    trigger_dwell: float = 0.1
    release_dwell: float = 1.0
    base_deg: float = 1.0
    gain_deg: float = 3.0
    frequency: float = 1.0

    def validate(self) -> None:
        from .errors import FdiSettingsError

        if not (0 < self.trigger < 1 and self.trigger_dwell >= 0 and self.release_dwell >= 0
                and self.base_deg >= 0 and self.gain_deg >= 0 and self.frequency > 0):
            raise FdiSettingsError(f"supervisor settings out of range: {self}")


@dataclass
class SecondStageSettings:
    """Second filtering stage, Sec. IX: 0.2 Hz first-order low-pass, hysteresis 0.6 / 0.4."""

    cutoff: float = 0.2
    high: float = 0.6
    low: float = 0.4

    def validate(self) -> None:
        from .errors import FdiSettingsError

        if not (self.cutoff > 0 and 0 < self.low < self.high < 1):
            raise FdiSettingsError(f"second-stage settings out of range: {self}")
