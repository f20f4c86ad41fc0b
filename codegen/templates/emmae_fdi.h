/* emmae_fdi.h -- embeddable EMMAE fault detection and isolation (C99).
 *
 * One step processes the measurement taken at time t with the surface
 * commands that acted since the previous sample (with the setting servo_model,
 * the default, the filters take the deflections a model of the aircraft file's
 * servos makes of them: set it to 0 when u_prev holds measured surface
 * positions), exactly like the Python
 * emmae.fdi.EmmaeFdi.step: both call the same generated step function
 * (EMMAE_STEP: input checks, all EKFs and the Bayes test, declaration with
 * dwell times, the active supervisor, the second filtering stage and
 * second-fault handling).  This file and emmae_fdi.c hold only the API: the
 * settings, the state, input copies, the event ring and accessors.
 * Fixed-size state, no dynamic memory, no global mutable state: the caller
 * owns one emmae_fdi per aircraft.  Units: SI and radians.
 *
 * emmae_real (emmae_fdi_config.h) is double, or float when every file is compiled with
 * -DEMMAE_FLOAT (a single-precision FPU; add -fsingle-precision-constant with GCC so that no
 * operation is done in double).  In float, time stamps keep 24 bits: 1 ms at 8,192-16,384 s.
 */
#ifndef EMMAE_FDI_H
#define EMMAE_FDI_H

#include "emmae_fdi_config.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Settings (emmae.fdi.FdiSettings, field for field); emmae_default_settings fills the defaults. */
typedef struct {
@SETTINGS_FIELDS@
} emmae_settings;

typedef struct {
    emmae_settings s;
    emmae_real settings[EMMAE_NSETTINGS];   /* the settings vector of the generated functions */
    emmae_real state[EMMAE_NSTATE];         /* the FDI state; blocks at EMMAE_STATE_* */
    /* step inputs */
    emmae_real in_t, in_y[EMMAE_NY], in_V, in_u[EMMAE_NSURF];
    /* step outputs */
    emmae_real out_state[EMMAE_NSTATE];
    emmae_real out_status, out_reason, out_n_events;
    emmae_real out_event[EMMAE_NSURF], out_event_role[EMMAE_NSURF], out_event_dhat[EMMAE_NSURF];
    emmae_real out_R[EMMAE_STEP_OUT_R_LEN], out_loglik[EMMAE_NFILT], out_S[EMMAE_STEP_OUT_S_LEN];
    /* CasADi work arrays */
    long long iw[EMMAE_SZ_IW + 1];
    emmae_real w[EMMAE_SZ_W + 1];
    /* emmae_run, emmae_run_table: the last finite commands they read (the next call continues with them) */
    emmae_real run_u_prev[EMMAE_NSURF];
    /* samples by what happened to them: reason_count[r + 4] for reason r of emmae.codegen.fdi_logic.REASONS */
    long reason_count[9];
    /* the most recent events (ring buffer) */
    long n_events;
    emmae_real event_t[EMMAE_MAX_EVENTS], event_dhat[EMMAE_MAX_EVENTS];
    int event_surface[EMMAE_MAX_EVENTS];
    int event_kind[EMMAE_MAX_EVENTS];   /* 1 declared, 0 removed */
    int event_role[EMMAE_MAX_EVENTS];   /* 1 first fault (no other declared), 0 second */
} emmae_fdi;

#define EMMAE_OK 0
#define EMMAE_ERR_SETTINGS (-1)
#define EMMAE_ERR_TIME (-2)

void emmae_default_settings(emmae_settings *s);
/* Returns EMMAE_OK or EMMAE_ERR_SETTINGS (a setting out of its range, floor x filters >= 1, or
 * gust_meter set in a library generated without the gust states). */
int emmae_init(emmae_fdi *f, const emmae_settings *s);
/* Returns 1 if the sample was processed, 0 if skipped (non-finite input,
 * airspeed below V_min or above V_max, or a bank update that would not be finite; the state
 * is kept), or EMMAE_ERR_TIME when t does not increase (state kept).  Both
 * are counted in emmae_skipped. */
int emmae_step(emmae_fdi *f, emmae_real t, const emmae_real y[EMMAE_NY], emmae_real V, const emmae_real u_prev[EMMAE_NSURF]);
/* Supervisor excitation [rad] to add to the commands issued at t: the excitation of the
   suspected surfaces and the probe of the aircraft's lone surfaces (settings probe_deg, probe_hz). */
void emmae_excitation(emmae_fdi *f, emmae_real t, emmae_real out[EMMAE_NSURF]);
/* Best deflection estimate of surface i [rad] (frozen value for the first fault; NaN before the first commands). */
emmae_real emmae_estimate(const emmae_fdi *f, int i);
unsigned long emmae_size(void);
/* What the library was generated for: "<model> <kind> nfilt=.. nsurf=.. ny=.. nstate=.. nsettings=..
   real=double|float" (a binding checks it before it uses the library's state layout). */
const char *emmae_id(void);

/* A whole log in one call: row k holds t[k], y[5k..5k+4], V[k] and the commands
 * u[5k..5k+4] issued at t[k]; row k is processed with row k-1's commands (the first
 * row of a call with the last finite commands of the previous call, zero at first).  Writes
 * the probabilities after each row to p_out[NFILT k ..] (a skipped row repeats the
 * previous ones) and returns the number of processed rows.  Rows whose time does
 * not increase are skipped and counted, as are rows with a non-finite value. */
long emmae_run(emmae_fdi *f, long n, const emmae_real *t, const emmae_real *y, const emmae_real *V, const emmae_real *u,
               emmae_real *p_out);

/* The row of emmae replay's fdi.csv for the current state, as if a sample at t was just processed:
 * EMMAE_TABLE_NCOL values in the order of EMMAE_TABLE_COLUMN_NAMES (t, the probabilities, the second
 * stage, the declaration flags, the best deflection estimates [rad], the state estimate). */
void emmae_table_row(const emmae_fdi *f, emmae_real t, emmae_real row[EMMAE_TABLE_NCOL]);

/* A block of log rows in one call, writing the fdi.csv row of each processed sample.  rows holds
 * n rows of EMMAE_LOG_NCOL values in the order of EMMAE_LOG_COLUMN_NAMES (t, y, V, the commands issued
 * at t); row k is processed with the last finite commands before it, as in emmae_run (whose state it
 * shares: the two continue each other).  table receives EMMAE_TABLE_NCOL values per processed row
 * (room for n rows suffices).  The call stops early, after the row whose events bring the events of
 * this call above EMMAE_MAX_EVENTS - EMMAE_NSURF, so that the caller can read every one of them from
 * the ring before the next call; *n_read (if not null) receives the number of rows read, and the
 * caller continues from there.  Returns the number of table rows written. */
long emmae_run_table(emmae_fdi *f, long n, const emmae_real *rows, emmae_real *table, long *n_read);

/* CSV text of table rows (emmae_fdi_csv.c; a board build may leave that file out): each value as
 * printf's "%.12g" (NaN as nan, infinities as inf and -inf), comma separated, each row ending in CR LF
 * as in fdi.csv.  emmae_format_rows writes n rows of ncol values and a terminating NUL into buf
 * (size chars; EMMAE_CSV_CHARS(ncol) per row plus one suffice) and returns the number of chars
 * written, NUL excluded, or -1 if they do not fit. */
#define EMMAE_CSV_CHARS(ncol) (20 * (ncol) + 2)
long emmae_format_rows(const emmae_real *values, long n, int ncol, char *buf, long size);

/* Accessors (pointers into f, valid until the next emmae_step). */
const emmae_real *emmae_state(const emmae_fdi *f);                 /* EMMAE_NSTATE: the whole state */
const emmae_real *emmae_probabilities(const emmae_fdi *f);         /* EMMAE_NFILT: no fault, then the fault filters */
const emmae_real *emmae_surface_probabilities(const emmae_fdi *f); /* EMMAE_NSURF */
const emmae_real *emmae_filtered(const emmae_fdi *f);              /* EMMAE_NSURF + 1, second stage (0 or 1) */
const emmae_real *emmae_state_estimate(const emmae_fdi *f);        /* 5: p q r alpha beta */
const emmae_real *emmae_deflections(const emmae_fdi *f);           /* EMMAE_NSURF: the surface filters' estimates [rad] */
const emmae_real *emmae_declared_flags(const emmae_fdi *f);        /* EMMAE_NSURF: 1.0 declared, 0.0 not */
const emmae_real *emmae_excited_flags(const emmae_fdi *f);         /* EMMAE_NSURF: 1.0 while the supervisor excites it */
const emmae_real *emmae_step_output(const emmae_fdi *f, int k);    /* output k (EMMAE_STEP_OUT_*) of the last step;
                                                                  EMMAE_STEP_OUT_REASON says what happened to
                                                                  the sample (emmae.codegen.fdi_logic.REASONS) */
int emmae_declared(const emmae_fdi *f, int i);
int emmae_first_fault(const emmae_fdi *f);                     /* -1 if none */
long emmae_skipped(const emmae_fdi *f);
const long *emmae_reason_counts(const emmae_fdi *f);           /* 9 counts: reason r at index r + 4 */
long emmae_event_count(const emmae_fdi *f);
/* Event k (0 = the first ever; only the last EMMAE_MAX_EVENTS are kept); returns 0 if it is
 * not kept.  kind: 1 declared, 0 removed; role: 1 first fault, 0 second; dhat [rad]. */
int emmae_event(const emmae_fdi *f, long k, emmae_real *t, int *surface, int *kind, int *role, emmae_real *dhat);

#ifdef __cplusplus
}
#endif
#endif
