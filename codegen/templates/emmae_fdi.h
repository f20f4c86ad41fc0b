/* emmae_fdi.h -- embeddable EMMAE fault detection and isolation (C99).
 *
 * One step processes the measurement taken at time t with the surface
 * commands that acted since the previous sample, exactly like the Python
 * emmae.fdi.EmmaeFdi.step: all N+1 EKFs and the Bayes test (the generated
 * bank function), declaration with dwell times, the active supervisor's
 * excitation, the second filtering stage and second-fault handling.
 * Fixed-size state, no dynamic memory, no global mutable state: the caller
 * owns one emmae_fdi per aircraft.  Units: SI and radians.
 */
#ifndef EMMAE_FDI_H
#define EMMAE_FDI_H

#include "emmae_fdi_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Settings (emmae.fdi.FdiSettings); emmae_default_settings fills the defaults. */
typedef struct {
@SETTINGS_FIELDS@
} emmae_settings;

typedef struct {
    emmae_settings s;
    /* bank state: stacked corrected states, covariances, probabilities */
    double Z[EMMAE_NZ], P[EMMAE_NP], p[EMMAE_NFILT];
    /* bank outputs */
    double out_Z[EMMAE_NZ], out_P[EMMAE_NP], out_p[EMMAE_NFILT], xhat[5], R[5 * EMMAE_NFILT];
    double loglik[EMMAE_NFILT], out_dhat[EMMAE_NSURF], S[25 * EMMAE_NFILT];
    /* bank inputs */
    double y[5], U[EMMAE_NSURF * EMMAE_NFILT], V, Ts, Rw[5], qd, Rv[5], floor_;
    /* CasADi work arrays */
    long long iw[EMMAE_SZ_IW + 1];
    double w[EMMAE_SZ_W + 1];
    /* logic */
    double surface_p[EMMAE_NSURF], filtered[EMMAE_NSURF + 1], lowpass[EMMAE_NSURF + 1];
    double above[EMMAE_NSURF], below[EMMAE_NSURF], ex_above[EMMAE_NSURF], ex_below[EMMAE_NSURF];
    double dhat[EMMAE_NSURF], frozen, t_last, V_last, y_first[5], dt_set;
    int declared[EMMAE_NSURF], excited[EMMAE_NSURF];
    int first;          /* index of the isolated first fault, -1 if none */
    int started, pending_first;
    long skipped, n_events;
    /* the most recent events (ring buffer) */
    double event_t[EMMAE_MAX_EVENTS], event_dhat[EMMAE_MAX_EVENTS];
    int event_surface[EMMAE_MAX_EVENTS];
    int event_kind[EMMAE_MAX_EVENTS];   /* 1 declared, 0 removed */
    int event_role[EMMAE_MAX_EVENTS];   /* 1 first fault (no other declared), 0 second */
} emmae_fdi;

#define EMMAE_OK 0
#define EMMAE_ERR_SETTINGS (-1)
#define EMMAE_ERR_TIME (-2)

void emmae_default_settings(emmae_settings *s);
/* Returns EMMAE_OK or EMMAE_ERR_SETTINGS (out-of-range setting). */
int emmae_init(emmae_fdi *f, const emmae_settings *s);
/* Returns 1 if the sample was processed, 0 if skipped (non-finite input,
 * airspeed below V_min, or a bank update that would not be finite), or
 * EMMAE_ERR_TIME when t does not increase. */
int emmae_step(emmae_fdi *f, double t, const double y[5], double V, const double u_prev[EMMAE_NSURF]);
/* Supervisor excitation [rad] to add to the commands issued at t. */
void emmae_excitation(const emmae_fdi *f, double t, double out[EMMAE_NSURF]);
/* Best deflection estimate of surface i [rad] (frozen value for the first fault; NaN before the first commands). */
double emmae_estimate(const emmae_fdi *f, int i);
unsigned long emmae_size(void);

/* A whole log in one call: row k holds t[k], y[5k..5k+4], V[k] and the commands
 * u[5k..5k+4] issued at t[k]; row k is processed with row k-1's commands.  Writes
 * the probabilities after each row to p_out[NFILT k ..] (a skipped row repeats the
 * previous ones) and returns the number of processed rows, or EMMAE_ERR_TIME. */
long emmae_run(emmae_fdi *f, long n, const double *t, const double *y, const double *V, const double *u,
               double *p_out);

/* Accessors (pointers into f, valid until the next emmae_step). */
const double *emmae_probabilities(const emmae_fdi *f);         /* EMMAE_NFILT: no fault, then one per surface */
const double *emmae_surface_probabilities(const emmae_fdi *f); /* EMMAE_NSURF */
const double *emmae_filtered(const emmae_fdi *f);              /* EMMAE_NSURF + 1, second stage (0 or 1) */
const double *emmae_state_estimate(const emmae_fdi *f);        /* 5: p q r alpha beta */
const double *emmae_deflections(const emmae_fdi *f);           /* EMMAE_NSURF: the surface filters' estimates [rad] */
const int *emmae_declared_flags(const emmae_fdi *f);           /* EMMAE_NSURF */
const int *emmae_excited_flags(const emmae_fdi *f);            /* EMMAE_NSURF: supervisor exciting the surface */
int emmae_declared(const emmae_fdi *f, int i);
int emmae_first_fault(const emmae_fdi *f);                     /* -1 if none */
long emmae_skipped(const emmae_fdi *f);
long emmae_event_count(const emmae_fdi *f);
/* Event k (0 = the first ever; only the last EMMAE_MAX_EVENTS are kept); returns 0 if it is
 * not kept.  kind: 1 declared, 0 removed; role: 1 first fault, 0 second; dhat [rad]. */
int emmae_event(const emmae_fdi *f, long k, double *t, int *surface, int *kind, int *role, double *dhat);

#ifdef __cplusplus
}
#endif
#endif
