/* emmae_fdi.c -- see emmae_fdi.h.  The API around the generated step: every
 * FDI rule is in the generated EMMAE_STEP (emmae.codegen.fdi_logic). */
#include <math.h>
#include <string.h>

#include "emmae_fdi.h"

unsigned long emmae_size(void) { return (unsigned long)sizeof(emmae_fdi); }

#ifdef EMMAE_FLOAT
#define EMMAE_REAL_NAME "float"
#else
#define EMMAE_REAL_NAME "double"
#endif
const char *emmae_id(void) { return EMMAE_ID " real=" EMMAE_REAL_NAME; }

void emmae_default_settings(emmae_settings *s) {
@SETTINGS_DEFAULTS@
}

static int settings_ok(const emmae_settings *s) {
    return @SETTINGS_CHECKS@ &&
          s->floor_value * EMMAE_NFILT < 1;
}

int emmae_init(emmae_fdi *f, const emmae_settings *s) {
    const emmae_real *arg[EMMAE_SZ_ARG];
    emmae_real *res[EMMAE_SZ_RES];
    if (!settings_ok(s)) return EMMAE_ERR_SETTINGS;
    memset(f, 0, sizeof *f);
    f->s = *s;
@SETTINGS_PACK@
    arg[EMMAE_INIT_IN_SETTINGS] = f->settings;
    res[EMMAE_INIT_OUT_STATE] = f->state;
    EMMAE_INIT(arg, res, f->iw, f->w, 0);
    return EMMAE_OK;
}

static void log_event(emmae_fdi *f, emmae_real t, int i, int kind, int role, emmae_real d) {
    int k = (int)(f->n_events % EMMAE_MAX_EVENTS);
    f->event_t[k] = t;
    f->event_surface[k] = i;
    f->event_kind[k] = kind;
    f->event_role[k] = role;
    f->event_dhat[k] = d;
    f->n_events++;
}

int emmae_step(emmae_fdi *f, emmae_real t, const emmae_real y[EMMAE_NY], emmae_real V, const emmae_real u_prev[EMMAE_NSURF]) {
    const emmae_real *arg[EMMAE_SZ_ARG];
    emmae_real *res[EMMAE_SZ_RES];
    int i;
    f->in_t = t;
    memcpy(f->in_y, y, sizeof f->in_y);
    f->in_V = V;
    memcpy(f->in_u, u_prev, sizeof f->in_u);
    arg[EMMAE_STEP_IN_STATE] = f->state;
    arg[EMMAE_STEP_IN_T] = &f->in_t;
    arg[EMMAE_STEP_IN_Y] = f->in_y;
    arg[EMMAE_STEP_IN_V] = &f->in_V;
    arg[EMMAE_STEP_IN_U_PREV] = f->in_u;
    arg[EMMAE_STEP_IN_SETTINGS] = f->settings;
    res[EMMAE_STEP_OUT_STATE_NEXT] = f->out_state;
    res[EMMAE_STEP_OUT_STATUS] = &f->out_status;
    res[EMMAE_STEP_OUT_REASON] = &f->out_reason;
    res[EMMAE_STEP_OUT_N_EVENTS] = &f->out_n_events;
    res[EMMAE_STEP_OUT_EVENT] = f->out_event;
    res[EMMAE_STEP_OUT_EVENT_ROLE] = f->out_event_role;
    res[EMMAE_STEP_OUT_EVENT_DHAT] = f->out_event_dhat;
    res[EMMAE_STEP_OUT_R] = f->out_R;
    res[EMMAE_STEP_OUT_LOGLIK] = f->out_loglik;
    res[EMMAE_STEP_OUT_S] = f->out_S;
    EMMAE_STEP(arg, res, f->iw, f->w, 0);
    if (f->out_reason >= -4 && f->out_reason <= 4) f->reason_count[(int)f->out_reason + 4]++;
    if (f->out_status > 0) /* the step's contract: commit a processed sample, count a skipped one */
        memcpy(f->state, f->out_state, sizeof f->state);
    else
        f->state[EMMAE_STATE_skipped] += 1;
    if (f->out_n_events > 0)
        for (i = 0; i < EMMAE_NSURF; ++i)
            if (f->out_event[i] != 0)
                log_event(f, t, i, f->out_event[i] > 0, f->out_event_role[i] != 0, f->out_event_dhat[i]);
    if (f->out_status > 0) return 1;
    return f->out_status < 0 ? EMMAE_ERR_TIME : 0;
}

void emmae_excitation(emmae_fdi *f, emmae_real t, emmae_real out[EMMAE_NSURF]) {
    const emmae_real *arg[EMMAE_SZ_ARG];
    emmae_real *res[EMMAE_SZ_RES];
    f->in_t = t;
    arg[EMMAE_EXCITATION_IN_STATE] = f->state;
    arg[EMMAE_EXCITATION_IN_T] = &f->in_t;
    arg[EMMAE_EXCITATION_IN_SETTINGS] = f->settings;
    res[EMMAE_EXCITATION_OUT_EXCITATION] = out;
    EMMAE_EXCITATION(arg, res, f->iw, f->w, 0);
}

emmae_real emmae_estimate(const emmae_fdi *f, int i) { return f->state[EMMAE_STATE_estimate + i]; }
const emmae_real *emmae_state(const emmae_fdi *f) { return f->state; }
const emmae_real *emmae_probabilities(const emmae_fdi *f) { return f->state + EMMAE_STATE_p; }
const emmae_real *emmae_surface_probabilities(const emmae_fdi *f) { return f->state + EMMAE_STATE_sp; }
const emmae_real *emmae_filtered(const emmae_fdi *f) { return f->state + EMMAE_STATE_filtered; }
const emmae_real *emmae_state_estimate(const emmae_fdi *f) { return f->state + EMMAE_STATE_xhat; }
const emmae_real *emmae_deflections(const emmae_fdi *f) { return f->state + EMMAE_STATE_dhat; }
const emmae_real *emmae_declared_flags(const emmae_fdi *f) { return f->state + EMMAE_STATE_declared; }
const emmae_real *emmae_excited_flags(const emmae_fdi *f) { return f->state + EMMAE_STATE_excited; }
int emmae_declared(const emmae_fdi *f, int i) { return f->state[EMMAE_STATE_declared + i] != 0; }
int emmae_first_fault(const emmae_fdi *f) { return (int)f->state[EMMAE_STATE_first]; }
long emmae_skipped(const emmae_fdi *f) { return (long)f->state[EMMAE_STATE_skipped]; }
const long *emmae_reason_counts(const emmae_fdi *f) { return f->reason_count; }
long emmae_event_count(const emmae_fdi *f) { return f->n_events; }

const emmae_real *emmae_step_output(const emmae_fdi *f, int k) {
    switch (k) {
    case EMMAE_STEP_OUT_STATE_NEXT: return f->out_state;
    case EMMAE_STEP_OUT_STATUS: return &f->out_status;
    case EMMAE_STEP_OUT_REASON: return &f->out_reason;
    case EMMAE_STEP_OUT_N_EVENTS: return &f->out_n_events;
    case EMMAE_STEP_OUT_EVENT: return f->out_event;
    case EMMAE_STEP_OUT_EVENT_ROLE: return f->out_event_role;
    case EMMAE_STEP_OUT_EVENT_DHAT: return f->out_event_dhat;
    case EMMAE_STEP_OUT_R: return f->out_R;
    case EMMAE_STEP_OUT_LOGLIK: return f->out_loglik;
    case EMMAE_STEP_OUT_S: return f->out_S;
    default: return 0;
    }
}

int emmae_event(const emmae_fdi *f, long k, emmae_real *t, int *surface, int *kind, int *role, emmae_real *dhat) {
    long oldest = f->n_events > EMMAE_MAX_EVENTS ? f->n_events - EMMAE_MAX_EVENTS : 0;
    int j;
    if (k < oldest || k >= f->n_events) return 0;
    j = (int)(k % EMMAE_MAX_EVENTS);
    *t = f->event_t[j];
    *surface = f->event_surface[j];
    *kind = f->event_kind[j];
    *role = f->event_role[j];
    *dhat = f->event_dhat[j];
    return 1;
}

static void keep_commands(emmae_fdi *f, const emmae_real *u) {
    int i;
    for (i = 0; i < EMMAE_NSURF && isfinite(u[i]); ++i) {}
    if (i == EMMAE_NSURF) memcpy(f->run_u_prev, u, sizeof f->run_u_prev);
}

long emmae_run(emmae_fdi *f, long n, const emmae_real *t, const emmae_real *y, const emmae_real *V, const emmae_real *u,
               emmae_real *p_out) {
    long k, done = 0;
    int i;
    for (k = 0; k < n; ++k) {
        done += emmae_step(f, t[k], y + EMMAE_NY * k, V[k], f->run_u_prev) == 1;
        for (i = 0; i < EMMAE_NFILT; ++i) p_out[EMMAE_NFILT * k + i] = f->state[EMMAE_STATE_p + i];
        keep_commands(f, u + EMMAE_NSURF * k);
    }
    return done;
}

void emmae_table_row(const emmae_fdi *f, emmae_real t, emmae_real row[EMMAE_TABLE_NCOL]) {
    row[0] = t;
    memcpy(row + EMMAE_TABLE_P, f->state + EMMAE_STATE_p, EMMAE_NFILT * sizeof *row);
    memcpy(row + EMMAE_TABLE_PF, f->state + EMMAE_STATE_filtered, (EMMAE_NSURF + 1) * sizeof *row);
    memcpy(row + EMMAE_TABLE_FAULT, f->state + EMMAE_STATE_declared, EMMAE_NSURF * sizeof *row);
    memcpy(row + EMMAE_TABLE_DHAT, f->state + EMMAE_STATE_estimate, EMMAE_NSURF * sizeof *row);
    memcpy(row + EMMAE_TABLE_XHAT, f->state + EMMAE_STATE_xhat, EMMAE_STATE_xhat_LEN * sizeof *row);
}

long emmae_run_table(emmae_fdi *f, long n, const emmae_real *rows, emmae_real *table, long *n_read) {
    long k = 0, done = 0, n0 = f->n_events;
    while (k < n) {
        const emmae_real *r = rows + (long)EMMAE_LOG_NCOL * k++;
        if (emmae_step(f, r[EMMAE_LOG_T], r + EMMAE_LOG_Y, r[EMMAE_LOG_V], f->run_u_prev) == 1)
            emmae_table_row(f, r[EMMAE_LOG_T], table + (long)EMMAE_TABLE_NCOL * done++);
        keep_commands(f, r + EMMAE_LOG_U);
        if (f->n_events - n0 > EMMAE_MAX_EVENTS - EMMAE_NSURF) break;
    }
    if (n_read) *n_read = k;
    return done;
}
