"""Filter banks on their own: the N+1 EMMAE filters and the classical kN+1 MMAE bank.

Each step is one call of a generated, compiled function (``<model>_emmae_bank``
or ``<model>_mmae_bank``) through CasADi's buffer interface: all EKF cycles
(Sec. IV.C), the log-domain Bayes recursion with floor (Eqs. 23-24) and the
probability-weighted state estimate (Sec. V).  The FDI system
(:class:`emmae.fdi.EmmaeFdi`) calls the same bank inside its generated step;
this class serves studies of the bank alone.
"""
from __future__ import annotations

import math

import numpy as np

from emmae.codegen import fast_sum, FunctionSet
from emmae.codegen.fdi_settings import check_structure, settings_vector
from emmae.models import FILTER_STATE
from emmae.models.errors import ConfigurationError

from .errors import FdiSettingsError, MeasurementError
from .settings import FdiSettings



def checked_index(k, names, what: str) -> int:
    """``k`` as an index into ``names`` (an :class:`IndexError` naming them if it is none)."""
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 0 <= k < len(names):
        raise IndexError(f"{what} index must be a whole number 0 to {len(names) - 1} ({', '.join(names)}), got {k!r}")
    return int(k)


class BankViews:
    """Per-filter views of a bank's arrays, shared by :class:`FilterBank` and the FDI bindings.

    Uses ``sizes``, ``n_filters``, ``names`` and the flat arrays ``_Z_view``, ``_P_view`` (corrected
    states and column-major covariances) and ``_R_view``, ``_ll_view``, ``_S_view`` (the last
    update's residuals, log-likelihoods and residual covariances).
    """

    @property
    def residuals(self) -> np.ndarray:
        """Residuals y_k - h(z(k|k-1)) of the last update, shape (n_filters, 5)."""
        return self._R_view.reshape(self.n_filters, len(FILTER_STATE))

    @property
    def loglik(self) -> np.ndarray:
        """Gaussian log-likelihood of each filter's residual, Eq. (24)."""
        return self._ll_view

    @property
    def residual_covariances(self) -> np.ndarray:
        """Residual covariance S = H P H' + Rv of each filter, shape (n_filters, 5, 5)."""
        return self._S_view.reshape(self.n_filters, len(FILTER_STATE), len(FILTER_STATE))

    def covariance(self, k: int) -> np.ndarray:
        """Corrected covariance matrix of filter ``k``."""
        k = checked_index(k, self.names, "filter")
        op = sum(n * n for n in self.sizes[:k])
        n = self.sizes[k]
        return self._P_view[op:op + n * n].reshape(n, n, order="F")

    def filter_state(self, k: int) -> np.ndarray:
        """Corrected state of filter ``k``."""
        k = checked_index(k, self.names, "filter")
        oz = sum(self.sizes[:k])
        return self._Z_view[oz:oz + self.sizes[k]]


class FilterBank(BankViews):
    """A bank of EKFs with its hypothesis probabilities.

    Parameters
    ----------
    functions : FunctionSet
        Generated functions of the aircraft.
    settings : FdiSettings
        Its noise intensities, Rv and floor are read at construction: a later change of them needs a new bank.
    kind : {"emmae", "mmae"}
        N+1 EMMAE filters (deflection estimated; 2N + 1 with the registry's float filters) or
        the classical bank with k fixed loss-of-effectiveness levels per surface (Eq. 2).

    Attributes
    ----------
    names : list of str
        One label per filter: ``nf``, the surface names (EMMAE; then ``<surface>_float`` with
        float filters) or ``<surface>@<lambda>`` (MMAE).
    p : ndarray
        Current probabilities, one per filter.
    xhat : ndarray (5,)
        Probability-weighted state estimate [p q r alpha beta].
    dhat : ndarray (N,) or (2N,)
        Deflection estimates [rad] of the surface filters, in bank order (EMMAE; NaN for MMAE).
    residuals : ndarray (n_filters, 5)
        Residuals y_k - h(z(k|k-1)).
    residual_covariances : ndarray (n_filters, 5, 5)
    loglik : ndarray (n_filters,)
    """

    def __init__(self, functions: FunctionSet, settings: FdiSettings | None = None, kind: str = "emmae"):
        if kind not in ("emmae", "mmae"):
            raise ConfigurationError(f"kind must be 'emmae' or 'mmae', got {kind!r}")
        self.settings = settings or FdiSettings()
        self.settings.validate()
        self.kind = kind
        reg = functions.registry
        check_structure(self.settings, reg)
        self.surfaces = reg.surfaces
        self._shared = reg.shared_states
        self._vaneless = reg.measurement != "paper"
        self.sizes = reg.bank_sizes(kind)
        self.n_filters = len(self.sizes)
        self.names = reg.filter_names(kind)
        self.surface_of = [None if i is None else self.surfaces.names[i] for i in reg.surface_of(kind)]
        self._fault_surface = [i for i in reg.surface_of(kind) if i is not None]
        if not self.settings.floor * self.n_filters < 1:
            raise FdiSettingsError(
                f"probability floor {self.settings.floor} is too large for {self.n_filters} filters "
                f"(floor x filters must stay below 1)")
        f = self._f = functions.fast(f"{kind}_bank")
        self._start = functions.fast(f"{kind}_bank_start")
        s = self.settings
        self._noise = functions.fast(f"{kind}_bank_noise")
        self._estimates = functions.fast(f"{kind}_bank_estimates")
        self._noise.arg("settings")[:] = settings_vector(s)
        self._dt = None
        self._set_period(s.Ts)
        f.arg("Rv")[:] = s.Rv
        f.arg("floor")[:] = s.floor
        if reg.gusts:
            f.arg("gust_rms")[:] = s.gust_rms
        self._Z, self._P, self._p = f.arg("Z_prev"), f.arg("P_prev"), f.arg("p_prior")
        self._y, self._U, self._V = f.arg("y"), f.arg("U").reshape(self.n_filters, len(self.surfaces)), f.arg("V")
        self._out_Z, self._out_P, self._out_p = f.res("Z"), f.res("P"), f.res("p")
        self._out_xhat, self._out_R, self._out_ll = f.res("xhat"), f.res("R"), f.res("loglik")
        self._out_dhat = f.res("dhat") if kind == "emmae" else None
        self._out_S = f.res("S")
        self._Z_view, self._P_view = self._Z, self._P
        self._R_view, self._ll_view, self._S_view = self._out_R, self._out_ll, self._out_S
        self.initialized = False
        self.reset_probabilities()

    # ------------------------------------------------------------------ state
    def reset_probabilities(self) -> None:
        """All probability on the no-fault hypothesis (as far as the floor allows)."""
        fl = self.settings.floor
        self._p[:] = fl
        self._p[0] = 1 - (self.n_filters - 1) * fl

    def initialize(self, y, u, V: float | None = None) -> None:
        """Filter states from a measurement (at airspeed ``V`` [m/s], which the vane-less set needs);
        deflection states at the commands [rad], rate states at 0; covariances P0 from the
        settings (``<model>_<kind>_bank_start``, built from the FDI step's own start pieces)."""
        y, u = np.asarray(y, dtype=float), np.asarray(u, dtype=float)
        if y.shape != (self._f.arg("y").size,) or u.shape != (len(self.surfaces),):
            raise MeasurementError(f"initialize needs y of shape ({self._f.arg('y').size},) and u of shape "
                                   f"({len(self.surfaces)},), got {y.shape} and {u.shape}")
        if self._vaneless and (V is None or not (math.isfinite(V) and V > 0)):
            raise MeasurementError(f"the vane-less measurement set starts its filters from y and a positive, "
                                   f"finite airspeed V, got {V!r}")
        f = self._start
        f.arg("settings")[:] = settings_vector(self.settings)
        f.arg("y")[:], f.arg("V")[:], f.arg("u")[:] = y, 0.0 if V is None else V, u
        f.eval()
        self._Z[:] = f.res("Z")
        self._P[:] = f.res("P")
        self._out_Z[:] = self._Z
        self._out_p[:] = self._p
        self._out_xhat[:] = self._Z[:5]
        if self._out_dhat is not None:
            self._out_dhat[:] = u[self._fault_surface]
        self._out_R[:] = 0.0
        self._out_ll[:] = 0.0
        self.initialized = True

    # ------------------------------------------------------------------- step
    def step(self, y, U, V: float, Ts: float | None = None) -> bool:
        """One EKF cycle of every filter and the Bayes update (False, state kept, if it is not finite).

        Parameters
        ----------
        y : array (5,)
            Measurement of step k, the functions' set [rad/s, rad] or [rad/s, m/s^2].
        U : array (N,) or (n_filters, N)
            Surface inputs of step k-1 [rad]; a single vector feeds every filter,
            a matrix feeds row i to filter i (second-fault handling, Sec. X).
        V : float
            Airspeed of step k-1 [m/s].
        Ts : float, optional
            Time since step k-1 [s] (default: ``settings.Ts``).

        Returns
        -------
        bool
            False when the update is not finite (a NaN or infinite input, or a measurement so
            large the update overflows): the states, covariances and probabilities are kept,
            ``xhat`` and ``dhat`` are those of the kept states, and the residuals,
            log-likelihoods and residual covariances are the failed update's.

        Raises
        ------
        MeasurementError
            ``y`` or ``U`` of the wrong shape, or a period ``Ts`` that is not positive.
        """
        y = np.asarray(y, dtype=float)
        if y.shape != self._y.shape:
            raise MeasurementError(f"y must have shape {self._y.shape}, got {y.shape}")
        self._y[:] = y
        U = np.asarray(U, dtype=float)
        if U.shape == (len(self.surfaces),) or U.shape == self._U.shape:
            self._U[:] = U
        else:
            raise MeasurementError(f"inputs must have shape ({len(self.surfaces)},) or {self._U.shape}, got {U.shape}")
        dt = self.settings.Ts if Ts is None else Ts
        if not (isinstance(dt, (float, int, np.floating, np.integer)) and dt > 0):  # NaN included
            raise MeasurementError(f"the period Ts must be positive [s], got {dt!r}")
        self._V[0] = V
        self._set_period(dt)
        self._f.eval()
        if not math.isfinite(fast_sum(self._out_Z) + fast_sum(self._out_P) + fast_sum(self._out_p)):
            self._kept_estimates()
            return False
        self._Z[:] = self._out_Z
        self._P[:] = self._out_P
        self._p[:] = self._out_p
        return True

    def _kept_estimates(self) -> None:
        """``xhat`` and ``dhat`` of the kept states, after an update that was not finite
        (``<model>_<kind>_bank_estimates``, the bank's own rule)."""
        f = self._estimates
        f.arg("Z")[:], f.arg("p")[:] = self._Z, self._p
        f.eval()
        self._out_xhat[:] = f.res("xhat")
        if self._out_dhat is not None:
            self._out_dhat[:] = f.res("dhat")

    def _set_period(self, dt: float) -> None:
        """Prediction period and the process noise it accumulates (``<model>_<kind>_bank_noise``,
        the FDI step's own noise with no surface declared: Q = intensity x dt)."""
        if dt != self._dt:
            self._f.arg("Ts")[0] = dt
            self._noise.arg("dt")[0] = dt
            self._noise.eval()
            for n in self._noise.name_out:
                self._f.arg(n)[:] = self._noise.res(n)
            self._dt = dt

    @property
    def p(self) -> np.ndarray:
        return self._p

    @property
    def xhat(self) -> np.ndarray:
        return self._out_xhat

    @property
    def dhat(self) -> np.ndarray:
        return self._out_dhat if self._out_dhat is not None else np.full(len(self.surfaces), np.nan)

    def state(self, k: int) -> np.ndarray:
        """Corrected state of filter ``k`` (:meth:`filter_state`)."""
        return self.filter_state(k)

    def surface_probabilities(self) -> np.ndarray:
        """Probability that each surface has failed (MMAE: summed over its fault levels)."""
        out = np.zeros(len(self.surfaces))
        for k in range(1, self.n_filters):
            out[self.surfaces.index(self.surface_of[k])] += self._p[k]
        return out
