/* emmae_fdi.c -- see emmae_fdi.h.  A line-by-line port of
 * emmae.fdi.system.EmmaeFdi and emmae.fdi.bank.FilterBank (same order of
 * floating-point operations, so both give the same numbers). */
#include <math.h>
#include <string.h>

#include "emmae_fdi.h"

#define EMMAE_PI 3.14159265358979323846

static const int sizes[EMMAE_NFILT] = EMMAE_SIZES;
static const int surface_of[EMMAE_NFILT] = EMMAE_SURFACE_OF;

unsigned long emmae_size(void) { return (unsigned long)sizeof(emmae_fdi); }

void emmae_default_settings(emmae_settings *s) {
@SETTINGS_DEFAULTS@
}

static int finite_all(const double *v, int n) {
    int i;
    for (i = 0; i < n; ++i)
        if (!isfinite(v[i])) return 0;
    return 1;
}

static void bank_reset_probabilities(emmae_fdi *f) {
    int i;
    for (i = 0; i < EMMAE_NFILT; ++i) f->p[i] = f->s.floor_value;
    f->p[0] = 1 - (EMMAE_NFILT - 1) * f->s.floor_value;
}

static void bank_initialize(emmae_fdi *f, const double *y, const double *u) {
    int k, i, j, oz = 0, op = 0;
    for (k = 0; k < EMMAE_NFILT; ++k) {
        int n = sizes[k];
        for (i = 0; i < 5; ++i) f->Z[oz + i] = y[i];
        if (n > 5) f->Z[oz + 5] = u[surface_of[k]];
        for (i = 0; i < n * n; ++i) f->P[op + i] = 0.0;
        for (j = 0; j < n; ++j) f->P[op + j * n + j] = j < 5 ? f->s.P0_state : f->s.P0_delta;
        oz += n;
        op += n * n;
    }
    memcpy(f->out_Z, f->Z, sizeof f->Z);
    memcpy(f->out_p, f->p, sizeof f->p);
    memcpy(f->xhat, y, 5 * sizeof(double));
    for (i = 0; i < EMMAE_NSURF; ++i) f->out_dhat[i] = u[i];
    for (i = 0; i < 5 * EMMAE_NFILT; ++i) f->R[i] = 0.0;
    for (i = 0; i < EMMAE_NFILT; ++i) f->loglik[i] = 0.0;
}

static void bank_set_period(emmae_fdi *f, double dt) {
    int i;
    if (dt != f->dt_set) {
        f->Ts = dt;
        for (i = 0; i < 5; ++i) f->Rw[i] = f->s.Rw[i] * dt;
        f->qd = f->s.q_delta * dt;
        f->dt_set = dt;
    }
}

/* returns 1 on success; the state is untouched when the update is not finite */
static int bank_step(emmae_fdi *f, const double *y, double V, double dt) {
    const double *arg[11];
    double *res[8];
    memcpy(f->y, y, 5 * sizeof(double));
    f->V = V;
    bank_set_period(f, dt);
    arg[0] = f->Z; arg[1] = f->P; arg[2] = f->p; arg[3] = f->y; arg[4] = f->U; arg[5] = &f->V;
    arg[6] = &f->Ts; arg[7] = f->Rw; arg[8] = &f->qd; arg[9] = f->Rv; arg[10] = &f->floor_;
    res[0] = f->out_Z; res[1] = f->out_P; res[2] = f->out_p; res[3] = f->xhat; res[4] = f->R;
    res[5] = f->loglik; res[6] = f->out_dhat; res[7] = f->S;
    EMMAE_BANK(arg, res, f->iw, f->w, 0);
    if (!finite_all(f->out_Z, EMMAE_NZ) || !finite_all(f->out_P, EMMAE_NP) || !finite_all(f->out_p, EMMAE_NFILT))
        return 0;
    memcpy(f->Z, f->out_Z, sizeof f->Z);
    memcpy(f->P, f->out_P, sizeof f->P);
    memcpy(f->p, f->out_p, sizeof f->p);
    return 1;
}

static void log_event(emmae_fdi *f, double t, int i, int kind, int role, double d) {
    int k = (int)(f->n_events % EMMAE_MAX_EVENTS);
    f->event_t[k] = t;
    f->event_surface[k] = i;
    f->event_kind[k] = kind;
    f->event_role[k] = role;
    f->event_dhat[k] = d;
    f->n_events++;
}

static int any_declared(const emmae_fdi *f) {
    int j;
    for (j = 0; j < EMMAE_NSURF; ++j)
        if (f->declared[j]) return 1;
    return 0;
}

double emmae_estimate(const emmae_fdi *f, int i) { return i == f->first ? f->frozen : f->dhat[i]; }

static void declare(emmae_fdi *f, double t, int i) {
    double d;
    int role = f->first < 0 && !any_declared(f);
    f->declared[i] = 1;
    d = f->dhat[i];
    if (f->s.second_fault && f->first < 0) {
        f->first = i;
        f->frozen = d;
    }
    log_event(f, t, i, 1, role, d);
}

static void remove_fault(emmae_fdi *f, double t, int i) {
    int j;
    f->declared[i] = 0;
    log_event(f, t, i, 0, i == f->first || f->first < 0, emmae_estimate(f, i));
    if (i == f->first) {
        f->first = -1;
        f->frozen = NAN;
        for (j = 0; j < EMMAE_NSURF; ++j) {
            if (f->declared[j] && f->s.second_fault) {
                f->first = j;
                f->frozen = f->dhat[j];
                break;
            }
        }
    }
}

static void update_logic(emmae_fdi *f, double dt) {
    const emmae_settings *s = &f->s;
    const double *p = f->p;
    double *sp = f->surface_p, a;
    int i;
    for (i = 0; i < EMMAE_NSURF; ++i) sp[i] = p[i + 1];
    if (f->first >= 0) {
        sp[f->first] = 1.0 - p[0];
        if (p[f->first + 1] > s->declare_threshold) f->frozen = f->dhat[f->first];
    }
    for (i = 0; i < EMMAE_NSURF; ++i) {
        f->above[i] = sp[i] > s->declare_threshold ? f->above[i] + dt : 0.0;
        f->below[i] = sp[i] < s->remove_threshold ? f->below[i] + dt : 0.0;
    }
    for (i = 0; i < EMMAE_NSURF; ++i) {
        if (!f->declared[i] && f->above[i] >= s->declare_dwell && sp[i] > s->declare_threshold)
            declare(f, f->t_last, i);
        else if (f->declared[i] && f->below[i] >= s->remove_dwell && sp[i] < s->remove_threshold)
            remove_fault(f, f->t_last, i);
    }
    if (s->supervisor) {
        for (i = 0; i < EMMAE_NSURF; ++i) {
            f->ex_above[i] = sp[i] > s->trigger ? f->ex_above[i] + dt : 0.0;
            f->ex_below[i] = sp[i] <= s->trigger ? f->ex_below[i] + dt : 0.0;
            if (f->ex_above[i] >= s->trigger_dwell) f->excited[i] = 1;
            if (f->ex_below[i] >= s->release_dwell) f->excited[i] = 0;
        }
    }
    a = dt > 0 ? dt / (1.0 / (2 * EMMAE_PI * s->cutoff) + dt) : 1.0;
    f->lowpass[0] += a * (p[0] - f->lowpass[0]);
    for (i = 0; i < EMMAE_NSURF; ++i) f->lowpass[i + 1] += a * (sp[i] - f->lowpass[i + 1]);
    for (i = 0; i < EMMAE_NSURF + 1; ++i)
        f->filtered[i] = f->lowpass[i] > s->high ? 1.0 : (f->lowpass[i] < s->low ? 0.0 : f->filtered[i]);
}

int emmae_init(emmae_fdi *f, const emmae_settings *s) {
    int i;
    if (!(s->Ts > 0 && s->q_delta > 0 && s->floor_value > 0 && s->floor_value < 1.0 / 7 &&
          s->floor_value * EMMAE_NFILT < 1 && s->V_min > 0 && s->max_gap >= s->Ts &&
          s->remove_threshold < s->declare_threshold && s->declare_threshold < 1 && s->declare_dwell >= 0 &&
          s->remove_dwell >= 0 && s->P0_state > 0 && s->P0_delta > 0 && s->trigger > 0 && s->trigger < 1 &&
          s->trigger_dwell >= 0 && s->release_dwell >= 0 && s->base_deg >= 0 && s->gain_deg >= 0 &&
          s->frequency > 0 && s->cutoff > 0 && s->low > 0 && s->low < s->high && s->high < 1))
        return EMMAE_ERR_SETTINGS;
    for (i = 0; i < 5; ++i)
        if (!(s->Rw[i] > 0 && s->Rv[i] > 0)) return EMMAE_ERR_SETTINGS;
    memset(f, 0, sizeof *f);
    f->s = *s;
    for (i = 0; i < 5; ++i) f->Rv[i] = s->Rv[i];
    f->floor_ = s->floor_value;
    f->dt_set = -1.0;
    bank_set_period(f, s->Ts);
    bank_reset_probabilities(f);
    f->filtered[0] = 1.0;
    f->lowpass[0] = 1.0;
    f->first = -1;
    f->frozen = NAN;
    for (i = 0; i < EMMAE_NSURF; ++i) f->dhat[i] = NAN;
    return EMMAE_OK;
}

int emmae_step(emmae_fdi *f, double t, const double y[5], double V, const double u_prev[EMMAE_NSURF]) {
    static const double zeros[EMMAE_NSURF] = {0};
    double dt;
    int k, i;
    if (!finite_all(y, 5) || !isfinite(V) || !finite_all(u_prev, EMMAE_NSURF) || !isfinite(t) || V < f->s.V_min) {
        f->skipped++;
        return 0;
    }
    if (!f->started) {
        bank_initialize(f, y, zeros);
        memcpy(f->y_first, y, 5 * sizeof(double));
        f->pending_first = 1;
        f->started = 1;
        f->t_last = t;
        f->V_last = V;
        update_logic(f, 0.0);
        return 1;
    }
    dt = t - f->t_last;
    if (!(dt > 0)) return EMMAE_ERR_TIME;
    if (f->pending_first) {
        bank_initialize(f, f->y_first, u_prev);
        f->pending_first = 0;
    }
    if (dt > f->s.max_gap) {
        bank_initialize(f, y, u_prev);
    } else {
        for (k = 0; k < EMMAE_NFILT; ++k)
            for (i = 0; i < EMMAE_NSURF; ++i) f->U[k * EMMAE_NSURF + i] = u_prev[i];
        if (f->first >= 0) {
            for (k = 1; k < EMMAE_NFILT; ++k) f->U[k * EMMAE_NSURF + f->first] = f->frozen;
            for (i = 0; i < EMMAE_NSURF; ++i) f->U[(f->first + 1) * EMMAE_NSURF + i] = u_prev[i];
        }
        if (!bank_step(f, y, f->V_last, dt)) {
            f->skipped++;
            return 0;
        }
    }
    f->t_last = t;
    f->V_last = V;
    for (i = 0; i < EMMAE_NSURF; ++i) f->dhat[i] = f->out_dhat[i];
    update_logic(f, dt);
    return 1;
}

void emmae_excitation(const emmae_fdi *f, double t, double out[EMMAE_NSURF]) {
    int i, any = 0;
    double c;
    for (i = 0; i < EMMAE_NSURF; ++i) {
        out[i] = 0.0;
        any |= f->excited[i];
    }
    if (!f->s.supervisor || !any) return;
    c = cos(2 * EMMAE_PI * f->s.frequency * t);
    for (i = 0; i < EMMAE_NSURF; ++i)
        if (f->excited[i]) out[i] = (f->s.base_deg + f->s.gain_deg * (1.0 - f->surface_p[i])) * (EMMAE_PI / 180) * c;
}

const double *emmae_probabilities(const emmae_fdi *f) { return f->p; }
const double *emmae_surface_probabilities(const emmae_fdi *f) { return f->surface_p; }
const double *emmae_filtered(const emmae_fdi *f) { return f->filtered; }
const double *emmae_state_estimate(const emmae_fdi *f) { return f->xhat; }
const double *emmae_deflections(const emmae_fdi *f) { return f->dhat; }
const int *emmae_declared_flags(const emmae_fdi *f) { return f->declared; }
const int *emmae_excited_flags(const emmae_fdi *f) { return f->excited; }
int emmae_declared(const emmae_fdi *f, int i) { return f->declared[i]; }
int emmae_first_fault(const emmae_fdi *f) { return f->first; }
long emmae_skipped(const emmae_fdi *f) { return f->skipped; }
long emmae_event_count(const emmae_fdi *f) { return f->n_events; }

int emmae_event(const emmae_fdi *f, long k, double *t, int *surface, int *kind, int *role, double *dhat) {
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

long emmae_run(emmae_fdi *f, long n, const double *t, const double *y, const double *V, const double *u,
               double *p_out) {
    double u_prev[EMMAE_NSURF] = {0};
    long k, done = 0;
    int i, r;
    for (k = 0; k < n; ++k) {
        r = emmae_step(f, t[k], y + 5 * k, V[k], u_prev);
        if (r < 0) return r;
        done += r;
        for (i = 0; i < EMMAE_NFILT; ++i) p_out[EMMAE_NFILT * k + i] = f->p[i];
        if (finite_all(u + EMMAE_NSURF * k, EMMAE_NSURF))
            for (i = 0; i < EMMAE_NSURF; ++i) u_prev[i] = u[EMMAE_NSURF * k + i];
    }
    return done;
}
