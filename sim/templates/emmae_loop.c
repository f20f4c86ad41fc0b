/* emmae_loop.c -- the closed loop of emmae.sim.simulation, one compiled step at a time.
 *
 * Each step follows the step contract of emmae/sim/simulation.py (its module docstring) and the
 * reference loop Simulation.run, operation for operation, so that both engines give the same
 * numbers: every model (Dryden filters, air data, FDI step and excitation, autopilot, the
 * allocator's QP data, KKT certificate and moments, the 6-DOF) is a generated CasADi function
 * called through the pointer the Python side found in the compiled library the reference engine
 * uses; the allocation QPs are solved by OSQP's generated embedded workspaces (the same solver
 * code and settings as the Python engine's OSQP).  Only glue is written here: sensor noise
 * scaling, servo lag, rate and position limits and the faults' effect on the surfaces
 * (the faults' schedule is computed in Python, emmae.sim.compiled_loop), thrust lag,
 * waypoint guidance, limit merging and the stops.  Noise samples come in per step from Python
 * (the reference engine's generators, drawn in blocks).
 *
 * Every array is owned by the caller and bound by name (emmae_loop_slot_names); no global
 * state except OSQP's two workspaces (one run per loaded library at a time).
 */
#include <math.h>
#include <string.h>
#include "osqp.h"
#include "@PREFIX@main_workspace.h"
#include "@PREFIX@twin_workspace.h"

typedef long long emmae_int;
typedef int (*emmae_fn)(const double **arg, double **res, emmae_int *iw, double *w, int mem);

/* The generated functions, in the order of emmae_loop_function_names. */
enum { F_GUSTS, F_AIR, F_FORCE, F_FDI, F_EXC, F_AUTOPILOT, F_PREPARE, F_GUESS, F_CERT, F_MOMENT, F_PLANT, F_DRYDEN,
       F_COUNT };
static const char *const FUNCTION_NAMES =
    "gusts airdata specific_force fdi_step fdi_excitation autopilot prepare certificate_guess certificate moment "
    "plant dryden";

#define SLOTS(X) \
    X(cfg) X(par) X(lower) X(upper) X(lag) X(max_step) X(rate_step) X(bias_y) X(sigma_y) X(steady) X(B) \
    X(H) X(c) X(D) X(D_inv) X(Mv) X(q0) X(waypoints) X(fdi_settings) X(cols) \
    X(s) X(servo) X(position) X(thrust) X(locked) X(locked_flag) X(faulty) X(wind_x) X(ap_state) \
    X(fdi_state) X(u_prev) X(alloc_prev) X(shortfall) X(counters) X(reason_counts) \
    X(n_sens) X(n_nav) X(n_wind) X(q0_step) X(pref_step) X(inj_still) X(fault_code) X(fault_a) X(fault_b) \
    X(data) X(log_p) X(log_sp) X(log_f) X(log_dec) X(log_dhat) X(log_xhat) X(log_first) \
    X(ev_t) X(ev_surface) X(ev_kind) X(ev_role) X(ev_dhat) \
    X(s_candidate) X(stop_value) X(qp_v) X(qp_lb) X(qp_ub) X(qp_delta) X(qp_pending) \
    X(fdi_next) X(fdi_R) X(fdi_loglik) X(fdi_S) X(work) X(iwork)
#define SLOT_ENUM(n) S_##n,
#define SLOT_NAME(n) #n " "
enum { SLOTS(SLOT_ENUM) S_COUNT };
static const char *const SLOT_NAMES = SLOTS(SLOT_NAME);

/* cfg: integer settings (as doubles), in this order */
enum { C_N, C_K0, C_K1, C_N_STEPS, C_HAS_FDI, C_TURB, C_ROTATIONAL, C_VANELESS, C_ESTIMATE, C_RECONFIGURE,
       C_HEALTHY, C_HAS_FAULTS, C_SUBSTEPS, C_N_WP, C_LAPS, C_FDI_NSTATE, C_NFILT, C_EV_CAP, C_PREFER,
       C_PAUSE, C_INJ_HEALTHY, C_COUNT };
static const char *const CFG_NAMES =
    "N k0 k1 n_steps has_fdi turbulence rotational vaneless estimate reconfigure healthy has_faults "
    "substeps n_waypoints laps fdi_nstate n_filters event_capacity prefer pause inject_healthy";
/* par: real parameters */
enum { P_TS, P_W20, P_SPAN, P_V_MIN, P_THETA_MAX, P_BIAS_V, P_SIGMA_V, P_SIG_ATT, P_SIG_POS, P_SIG_CLIMB,
       P_THRUST_MAX, P_THRUST_FAC, P_V_REF, P_H_REF, P_PSI_REF, P_RADIUS, P_CERT_TOL, P_RHO, P_COUNT };
static const char *const PAR_NAMES =
    "Ts W20 span V_min theta_max bias_V sigma_V sigma_attitude sigma_position sigma_climb thrust_max "
    "thrust_factor V_ref h_ref psi_ref radius certificate_tol rho";
/* cols: column offsets of the time-history row and of the FDI state's blocks */
enum { L_NCOL, L_T, L_STATE, L_AIR, L_Y, L_YV, L_CMD, L_TRUE, L_EXC, L_V, L_THR, L_THRUST, L_WIND, L_REF, L_GUST,
       L_F_P, L_F_SP, L_F_FILT, L_F_DEC, L_F_EXC, L_F_EST, L_F_XHAT, L_F_FIRST, L_F_SKIPPED, L_S_POS, L_S_EULER,
       L_S_RATES, L_COUNT };
static const char *const COL_NAMES =
    "ncol t state air y y_V cmd true exc v throttle thrust wind ref gust "
    "fdi_p fdi_sp fdi_filtered fdi_declared fdi_excited fdi_estimate fdi_xhat fdi_first fdi_skipped "
    "state_position state_euler state_rates"; /* and where pn, phi and p start in the 6-DOF state */
/* counters: persistent loop state */
enum { K_K, K_PHASE, K_DEGRADED, K_N_EVENTS, K_WP_INDEX, K_WP_LAP, K_STOP_K, K_COUNT };
static const char *const COUNTER_NAMES = "k phase degraded n_events wp_index wp_lap stop_k";

/* Return codes of emmae_loop_run */
#define EMMAE_LOOP_DONE 0          /* the block's steps are done */
#define EMMAE_LOOP_EVENTS 1        /* the event buffer is nearly full: read it, reset n_events, call again */
#define EMMAE_LOOP_FALLBACK_MAIN 2 /* the main QP has no certificate: solve qp_* exactly, call again */
#define EMMAE_LOOP_FALLBACK_TWIN 3 /* the same for the healthy twin's QP */
#define EMMAE_LOOP_STOP_AIRSPEED 4 /* airspeed below V_min at step stop_k (its row is not logged) */
#define EMMAE_LOOP_STOP_STATE 5    /* s_candidate after step stop_k fails the state checks */
#define EMMAE_LOOP_BAD_V 6         /* the virtual control of step stop_k is not finite */
#define EMMAE_LOOP_BAD_ESTIMATE 7  /* a declared surface's estimate is not finite */
#define EMMAE_LOOP_INJECTION 8     /* inject_healthy: the declared surfaces of step stop_k are not inj_still:
                                      write q0_step and pref_step from stop_k on for them, and inj_still */

#define MAXN 16
#define PI 3.141592653589793
#define TWO_PI 6.283185307179586

typedef struct {
    emmae_fn fn[F_COUNT];
    double *slot[S_COUNT];
    /* step temporaries kept across a fallback */
    double t, V, alpha, h, w_ned[3], g_ned[3], air[3], vned[3], y[5], Vm, nav[7], v[3], thr, ref[3];
    double q[MAXN], l[MAXN], u[MAXN], lb[MAXN], ub[MAXN], delta[MAXN], ql[MAXN], qu[MAXN], tlb[MAXN], tub[MAXN];
    double tdelta[MAXN], fixed[MAXN], value[MAXN], gusts6[6], wn[3], rn[3], exc[MAXN], ucmd[MAXN];
    double fdi_out_status, fdi_out_reason, fdi_out_nev, ev[MAXN], ev_role[MAXN], ev_dhat[MAXN];
    int degraded_step;
} emmae_loop;

unsigned long emmae_loop_size(void) { return (unsigned long)sizeof(emmae_loop); }
const char *emmae_loop_slot_names(void) { return SLOT_NAMES; }
const char *emmae_loop_function_names(void) { return FUNCTION_NAMES; }
const char *emmae_loop_cfg_names(void) { return CFG_NAMES; }
const char *emmae_loop_par_names(void) { return PAR_NAMES; }
const char *emmae_loop_col_names(void) { return COL_NAMES; }
const char *emmae_loop_counter_names(void) { return COUNTER_NAMES; }
int emmae_loop_max_surfaces(void) { return MAXN; }

void emmae_loop_bind(emmae_loop *L, int k, void *p) { L->slot[k] = (double *)p; }
void emmae_loop_bind_function(emmae_loop *L, int k, emmae_fn f) { L->fn[k] = f; }

#define SL(n) (L->slot[S_##n])
#define CFG(i) ((int)SL(cfg)[i])
#define PAR(i) (SL(par)[i])
#define COL(i) ((int)SL(cols)[i])

static void call(emmae_loop *L, int f, const double **arg, double **res) {
    L->fn[f](arg, res, (emmae_int *)(void *)SL(iwork), SL(work), 0);
}

/* Python's min(max(x, lo), hi) on floats */
static double pyclip(double x, double lo, double hi) {
    double m = (lo > x) ? lo : x;
    return (hi < m) ? hi : m;
}

/* Python's (a + pi) % (2 pi) - pi (emmae.sim.autopilot.wrap) */
static double wrap(double a) {
    double m = fmod(a + PI, TWO_PI);
    if (m != 0.0) {
        if (m < 0.0) m += TWO_PI;
    } else {
        m = 0.0;
    }
    return m - PI;
}

/* Reset OSQP's workspaces to their state after setup (warm start from zero, the initial rho). */
void emmae_loop_reset_qp(double rho, int n) {
    double z[MAXN];
    int i;
    for (i = 0; i < n; i++) z[i] = 0.0;
    osqp_warm_start(&@PREFIX@main_solver, z, z);
    osqp_update_rho(&@PREFIX@main_solver, rho);
    osqp_warm_start(&@PREFIX@twin_solver, z, z);
    osqp_update_rho(&@PREFIX@twin_solver, rho);
}

/* One OSQP solve and the KKT certificate: 1 with delta set, 0 for the exact fallback. */
static int solve_qp(emmae_loop *L, OSQPSolver *solver, const double *q, const double *l, const double *u,
                    const double *lb, const double *ub, double *delta) {
    int n = CFG(C_N), i, status;
    double sum = 0.0, ok = 0.0, xout[MAXN], tol = PAR(P_CERT_TOL);
    const double *arg[11];
    double *res[3];
    osqp_update_data_vec(solver, q, l, u);
    osqp_solve(solver);
    status = (int)solver->info->status_val;
    if (status != 1 && status != 2) return 0;
    for (i = 0; i < n; i++) sum += solver->solution->x[i];
    if (!isfinite(sum)) return 0;
    arg[0] = solver->solution->x; arg[1] = solver->solution->y; arg[2] = q; arg[3] = l; arg[4] = u;
    arg[5] = SL(H); arg[6] = &tol; arg[7] = SL(c); arg[8] = SL(D); arg[9] = lb; arg[10] = ub;
    res[0] = xout; res[1] = &ok; res[2] = delta;
    call(L, F_GUESS, arg, res);  /* the guess alone, then every swap (ControlAllocator._certified) */
    if (ok > 0.5) return 1;
    call(L, F_CERT, arg, res);
    return ok > 0.5;
}

static void prepare(emmae_loop *L, const double *fixed, const double *q0, double *q, double *l, double *u,
                    double *lb, double *ub) {
    const double *arg[11];
    double *res[5];
    arg[0] = L->v; arg[1] = SL(alloc_prev); arg[2] = fixed; arg[3] = L->value; arg[4] = SL(Mv); arg[5] = q0;
    arg[6] = SL(c); arg[7] = SL(D_inv); arg[8] = SL(lower); arg[9] = SL(upper); arg[10] = SL(rate_step);
    res[0] = q; res[1] = l; res[2] = u; res[3] = lb; res[4] = ub;
    call(L, F_PREPARE, arg, res);
}

/* Phase 0: from the plant state at t_k to the main QP's data. */
static int phase_sense(emmae_loop *L, long k) {
    int N = CFG(C_N), i, nfs = CFG(C_FDI_NSTATE);
    double *s = SL(s), *F = SL(fdi_state);
    const double *arg[12];
    double *res[10], x_true[5];
    const double *nsens = SL(n_sens) + (k - CFG(C_K0)) * 6, *nnav = SL(n_nav) + (k - CFG(C_K0)) * 7;
    const int pn = COL(L_S_POS), phi = COL(L_S_EULER), p = COL(L_S_RATES);
    double w20 = PAR(P_W20), span = PAR(P_SPAN), psi = s[phi + 2];
    L->t = (double)k * PAR(P_TS);
    L->h = -s[pn + 2];
    if (CFG(C_TURB)) {
        arg[0] = SL(wind_x); arg[1] = &L->h; arg[2] = &w20; arg[3] = &span; arg[4] = &psi;
        res[0] = L->gusts6; res[1] = L->wn; res[2] = L->rn;
        call(L, F_GUSTS, arg, res);
        for (i = 0; i < 3; i++) L->w_ned[i] = SL(steady)[i] + L->wn[i];
        for (i = 0; i < 3; i++) L->g_ned[i] = CFG(C_ROTATIONAL) ? L->rn[i] : 0.0;
    } else {
        for (i = 0; i < 3; i++) { L->w_ned[i] = SL(steady)[i]; L->g_ned[i] = 0.0; }
    }
    arg[0] = s; arg[1] = L->w_ned; res[0] = L->air; res[1] = L->vned;
    call(L, F_AIR, arg, res);
    L->V = L->air[0];
    L->alpha = L->air[1];
    if (L->V < PAR(P_V_MIN)) {
        SL(counters)[K_STOP_K] = (double)k;
        SL(stop_value)[0] = L->V;
        return EMMAE_LOOP_STOP_AIRSPEED;
    }
    x_true[0] = s[p]; x_true[1] = s[p + 1]; x_true[2] = s[p + 2];
    if (CFG(C_VANELESS)) {
        double f3[3];
        arg[0] = s; arg[1] = SL(position); arg[2] = SL(thrust); arg[3] = L->w_ned; res[0] = f3;
        call(L, F_FORCE, arg, res);
        x_true[3] = f3[1]; x_true[4] = f3[2];
    } else {
        x_true[3] = L->air[1]; x_true[4] = L->air[2];
    }
    for (i = 0; i < 5; i++) L->y[i] = x_true[i] + SL(bias_y)[i] + SL(sigma_y)[i] * nsens[i];
    L->Vm = L->V + PAR(P_BIAS_V) + PAR(P_SIGMA_V) * nsens[5];
    {
        double climb = -L->vned[2];
        L->nav[0] = s[phi] + PAR(P_SIG_ATT) * nnav[0];
        L->nav[1] = s[phi + 1] + PAR(P_SIG_ATT) * nnav[1];
        L->nav[2] = s[phi + 2] + PAR(P_SIG_ATT) * nnav[2];
        L->nav[3] = s[pn] + PAR(P_SIG_POS) * nnav[3];
        L->nav[4] = s[pn + 1] + PAR(P_SIG_POS) * nnav[4];
        L->nav[5] = -s[pn + 2] + PAR(P_SIG_POS) * nnav[5];
        L->nav[6] = climb + PAR(P_SIG_CLIMB) * nnav[6];
    }
    if (CFG(C_HAS_FDI)) {
        double Vm = L->Vm, t = L->t;
        arg[0] = F; arg[1] = &t; arg[2] = L->y; arg[3] = &Vm; arg[4] = SL(u_prev); arg[5] = SL(fdi_settings);
        res[0] = SL(fdi_next); res[1] = &L->fdi_out_status; res[2] = &L->fdi_out_reason; res[3] = &L->fdi_out_nev;
        res[4] = L->ev; res[5] = L->ev_role; res[6] = L->ev_dhat; res[7] = SL(fdi_R); res[8] = SL(fdi_loglik);
        res[9] = SL(fdi_S);
        call(L, F_FDI, arg, res);
        if (L->fdi_out_status > 0) {
            memcpy(F, SL(fdi_next), sizeof(double) * (size_t)nfs);
            if (L->fdi_out_nev != 0.0) {
                double *cnt = SL(counters);
                for (i = 0; i < N; i++) {
                    if (L->ev[i] != 0.0) {
                        long e = (long)cnt[K_N_EVENTS];
                        SL(ev_t)[e] = t; SL(ev_surface)[e] = (double)i; SL(ev_kind)[e] = L->ev[i] > 0 ? 1.0 : 0.0;
                        SL(ev_role)[e] = L->ev_role[i] != 0.0 ? 1.0 : 0.0; SL(ev_dhat)[e] = L->ev_dhat[i];
                        cnt[K_N_EVENTS] = (double)(e + 1);
                    }
                }
            }
        } else {
            F[COL(L_F_SKIPPED)] += 1.0;
        }
        SL(reason_counts)[(int)L->fdi_out_reason + 4] += 1.0;
    }
    /* autopilot: guidance references, then the control law */
    {
        const double *x_ctrl = (CFG(C_HAS_FDI) && CFG(C_ESTIMATE)) ? F + COL(L_F_XHAT) : L->y;
        double att[3], hh = L->nav[5], hdot = L->nav[6], Vref, href, ap_next[16];
        double *cnt = SL(counters);
        if (CFG(C_N_WP) == 0) {
            L->ref[0] = PAR(P_V_REF); L->ref[1] = PAR(P_H_REF); L->ref[2] = PAR(P_PSI_REF);
        } else {
            int idx = (int)cnt[K_WP_INDEX], lap = (int)cnt[K_WP_LAP], nwp = CFG(C_N_WP);
            const double *wp = SL(waypoints) + 4 * idx;
            double north = L->nav[3], east = L->nav[4];
            double dn = wp[0] - north, de = wp[1] - east;
            if (dn * dn + de * de < PAR(P_RADIUS) * PAR(P_RADIUS) && lap < CFG(C_LAPS)) {
                idx += 1;
                if (idx == nwp) { idx = 0; lap += 1; }
                wp = SL(waypoints) + 4 * idx;
                cnt[K_WP_INDEX] = (double)idx; cnt[K_WP_LAP] = (double)lap;
            }
            L->ref[0] = wp[3]; L->ref[1] = wp[2]; L->ref[2] = atan2(wp[1] - east, wp[0] - north);
        }
        att[0] = L->nav[0]; att[1] = L->nav[1]; att[2] = wrap(L->ref[2] - L->nav[2]);
        Vref = L->ref[0]; href = L->ref[1];
        arg[0] = x_ctrl; arg[1] = &L->Vm; arg[2] = att; arg[3] = &hh; arg[4] = &hdot; arg[5] = &Vref;
        arg[6] = &href; arg[7] = SL(ap_state); arg[8] = SL(shortfall);
        res[0] = L->v; res[1] = &L->thr; res[2] = ap_next;
        call(L, F_AUTOPILOT, arg, res);
        memcpy(SL(ap_state), ap_next, sizeof(double) * 7);
    }
    return -1;
}

/* The QP's linear term of step k: with the injection's offset unless there is none or it pauses
   (pause: while the FDI excites or has declared a surface, or with inject_healthy while it excites
   a surface it has not declared; NullSpaceInjection.paused is the Python engine's, and
   tests/test_compiled_loop.py flies both engines to the same numbers). */
static const double *step_q0(emmae_loop *L, long k) {
    int N = CFG(C_N), i;
    if (!CFG(C_PREFER)) return SL(q0);
    if (CFG(C_PAUSE) && CFG(C_HAS_FDI)) {
        const double *dec = SL(fdi_state) + COL(L_F_DEC), *exc = SL(fdi_state) + COL(L_F_EXC);
        for (i = 0; i < N; i++)
            if (CFG(C_INJ_HEALTHY) ? (exc[i] != 0.0 && dec[i] == 0.0) : (dec[i] != 0.0 || exc[i] != 0.0))
                return SL(q0);
    }
    return SL(q0_step) + (k - CFG(C_K0)) * N;
}

/* Whether the injection's rows of step k were written for other declared surfaces than the FDI's
   (inject_healthy: the pattern keeps the declared surfaces still). */
static int injection_stale(emmae_loop *L) {
    int N = CFG(C_N), i;
    const double *dec, *still = SL(inj_still);
    if (!CFG(C_PREFER) || !CFG(C_INJ_HEALTHY) || !CFG(C_HAS_FDI)) return 0;
    dec = SL(fdi_state) + COL(L_F_DEC);
    for (i = 0; i < N; i++)
        if ((dec[i] != 0.0) != (still[i] != 0.0)) return 1;
    return 0;
}

/* The main QP (phase 0 -> 1). */
static int phase_allocate(emmae_loop *L, long k) {
    int N = CFG(C_N), i, nfixed = 0;
    const double *q0 = step_q0(L, k);
    if (!isfinite(L->v[0] + L->v[1] + L->v[2])) {
        SL(counters)[K_STOP_K] = (double)k;
        for (i = 0; i < 3; i++) SL(qp_v)[i] = L->v[i];
        return EMMAE_LOOP_BAD_V;
    }
    for (i = 0; i < N; i++) { L->fixed[i] = 0.0; L->value[i] = 0.0; }
    if (CFG(C_HAS_FDI) && CFG(C_RECONFIGURE)) {
        const double *dec = SL(fdi_state) + COL(L_F_DEC), *est = SL(fdi_state) + COL(L_F_EST);
        for (i = 0; i < N; i++) {
            if (dec[i] != 0.0 && !isnan(est[i])) {
                if (!isfinite(est[i])) {
                    SL(counters)[K_STOP_K] = (double)k;
                    SL(stop_value)[0] = (double)i;
                    return EMMAE_LOOP_BAD_ESTIMATE;
                }
                L->fixed[i] = 1.0;
                L->value[i] = pyclip(est[i], SL(lower)[i], SL(upper)[i]);
                nfixed++;
            }
        }
    }
    prepare(L, L->fixed, q0, L->q, L->l, L->u, L->lb, L->ub);
    L->degraded_step = nfixed == N;
    if (L->degraded_step) {
        for (i = 0; i < N; i++) L->delta[i] = L->lb[i];
        return -1;
    }
    if (!solve_qp(L, &@PREFIX@main_solver, L->q, L->l, L->u, L->lb, L->ub, L->delta)) {
        for (i = 0; i < 3; i++) SL(qp_v)[i] = L->v[i];
        for (i = 0; i < N; i++) { SL(qp_lb)[i] = L->lb[i]; SL(qp_ub)[i] = L->ub[i]; }
        return EMMAE_LOOP_FALLBACK_MAIN;
    }
    return -1;
}

/* The healthy twin's QP, when a surface is merged and failed_command is "healthy" (phase 1 -> 2). */
static int phase_twin(emmae_loop *L, long k) {
    int N = CFG(C_N), i, any = 0;
    double nofix[MAXN], tq[MAXN], tl[MAXN], tu[MAXN];
    const double *q0 = step_q0(L, k);
    for (i = 0; i < N; i++) { any |= L->fixed[i] != 0.0; nofix[i] = 0.0; L->ucmd[i] = L->delta[i]; }
    if (!any || !CFG(C_HEALTHY)) return -1;
    prepare(L, nofix, q0, tq, tl, tu, L->tlb, L->tub);
    if (!solve_qp(L, &@PREFIX@twin_solver, tq, tl, tu, L->tlb, L->tub, L->tdelta)) {
        for (i = 0; i < 3; i++) SL(qp_v)[i] = L->v[i];
        for (i = 0; i < N; i++) { SL(qp_lb)[i] = L->tlb[i]; SL(qp_ub)[i] = L->tub[i]; }
        return EMMAE_LOOP_FALLBACK_TWIN;
    }
    for (i = 0; i < N; i++) if (L->fixed[i] != 0.0) L->ucmd[i] = L->tdelta[i];
    return -1;
}

/* n allocations of the main QP alone, one after the other on its persistent workspace (as the
 * Python allocator with failed_command "estimate"): case j has the virtual control v[3j ..], the
 * previous deflections prev[Nj ..] and the merged surfaces fixed[Nj ..] (0/1) at value[Nj ..].
 * Writes delta[Nj ..] and ok[j] (1: certified; 0: the case needs the exact fallback, delta is
 * not set) and returns the number of certified cases.  For benchmarks and tests of the QP path
 * of the step; needs cfg (N), par (certificate_tol) and the allocator's slots and functions. */
long emmae_loop_allocate_many(emmae_loop *L, long n, const double *v, const double *prev, const double *fixed,
                              const double *value, double *delta, double *ok) {
    int N = CFG(C_N), i, nfixed;
    long j, good = 0;
    double *keep_prev = SL(alloc_prev);
    for (j = 0; j < n; j++) {
        for (i = 0; i < 3; i++) L->v[i] = v[3 * j + i];
        nfixed = 0;
        for (i = 0; i < N; i++) { L->value[i] = value[N * j + i]; nfixed += fixed[N * j + i] != 0.0; }
        SL(alloc_prev) = (double *)(void *)(prev + N * j);
        prepare(L, fixed + N * j, SL(q0), L->q, L->l, L->u, L->lb, L->ub);
        if (nfixed == N) {
            for (i = 0; i < N; i++) delta[N * j + i] = L->lb[i];
            ok[j] = 1.0;
        } else {
            ok[j] = solve_qp(L, &@PREFIX@main_solver, L->q, L->l, L->u, L->lb, L->ub, delta + N * j) ? 1.0 : 0.0;
        }
        good += ok[j] != 0.0;
    }
    SL(alloc_prev) = keep_prev;
    return good;
}

/* Phase 2: commands, log row k, plant and wind to t_{k+1}. */
static int phase_advance(emmae_loop *L, long k) {
    int N = CFG(C_N), i, j;
    double *s = SL(s), *F = SL(fdi_state), moment[3], *row;
    const double *arg[6];
    double *res[1];
    long r = k - CFG(C_K0);
    arg[0] = SL(B); arg[1] = L->delta; res[0] = moment;
    call(L, F_MOMENT, arg, res);
    for (i = 0; i < 3; i++) SL(shortfall)[i] = moment[i] - L->v[i];
    for (i = 0; i < N; i++) SL(alloc_prev)[i] = L->ucmd[i];
    if (CFG(C_HAS_FDI)) {
        double t = L->t;
        arg[0] = F; arg[1] = &t; arg[2] = SL(fdi_settings); res[0] = L->exc;
        call(L, F_EXC, arg, res);
    } else {
        for (i = 0; i < N; i++) L->exc[i] = 0.0;
    }
    for (i = 0; i < N; i++) L->ucmd[i] = L->ucmd[i] + L->exc[i];
    SL(counters)[K_DEGRADED] += L->degraded_step ? 1.0 : 0.0;
    row = SL(data) + r * COL(L_NCOL);
    row[COL(L_T)] = L->t;
    for (i = 0; i < 12; i++) row[COL(L_STATE) + i] = s[i];
    for (i = 0; i < 3; i++) row[COL(L_AIR) + i] = L->air[i];
    for (i = 0; i < 5; i++) row[COL(L_Y) + i] = L->y[i];
    row[COL(L_YV)] = L->Vm;
    for (i = 0; i < N; i++) {
        row[COL(L_CMD) + i] = L->ucmd[i];
        row[COL(L_TRUE) + i] = SL(position)[i];
        row[COL(L_EXC) + i] = L->exc[i];
    }
    for (i = 0; i < 3; i++) {
        row[COL(L_V) + i] = L->v[i];
        row[COL(L_WIND) + i] = L->w_ned[i];
        row[COL(L_GUST) + i] = L->g_ned[i];
        row[COL(L_REF) + i] = L->ref[i];
    }
    row[COL(L_THR)] = L->thr;
    row[COL(L_THRUST)] = SL(thrust)[0];
    if (CFG(C_HAS_FDI)) {
        int nf = CFG(C_NFILT);
        for (j = 0; j < nf; j++) SL(log_p)[r * nf + j] = F[COL(L_F_P) + j];
        for (j = 0; j < N; j++) {
            SL(log_sp)[r * N + j] = F[COL(L_F_SP) + j];
            SL(log_dec)[r * N + j] = F[COL(L_F_DEC) + j];
            SL(log_dhat)[r * N + j] = F[COL(L_F_EST) + j];
        }
        for (j = 0; j <= N; j++) SL(log_f)[r * (N + 1) + j] = F[COL(L_F_FILT) + j];
        for (j = 0; j < 5; j++) SL(log_xhat)[r * 5 + j] = F[COL(L_F_XHAT) + j];
        SL(log_first)[r] = F[COL(L_F_FIRST)] < 0 ? -1.0 : (double)(int)F[COL(L_F_FIRST)];
    }
    if (k == CFG(C_N_STEPS) - 1) return -1;
    /* servos and faults over [t, t + Ts] (emmae.sim.plant.Actuators.step) */
    {
        double *servo = SL(servo), *pos = SL(position), newpos[MAXN], cmd, st;
        const double *lo = SL(lower), *hi = SL(upper);
        for (i = 0; i < N; i++) {
            cmd = fmin(fmax(L->ucmd[i], lo[i]), hi[i]);
            st = fmin(fmax((cmd - servo[i]) * SL(lag)[i], -SL(max_step)[i]), SL(max_step)[i]);
            servo[i] = fmin(fmax(servo[i] + st, lo[i]), hi[i]);
        }
        if (!CFG(C_HAS_FAULTS)) {
            for (i = 0; i < N; i++) pos[i] = servo[i];
        } else {
            const double *code = SL(fault_code) + r * N, *fa = SL(fault_a) + r * N, *fb = SL(fault_b) + r * N;
            double *lk = SL(locked), *lkf = SL(locked_flag), *faulty = SL(faulty);
            for (i = 0; i < N; i++) {
                int c = (int)code[i];
                double p = servo[i];
                if (c != 0) {
                    if (c == 1 || c == 2) {
                        if (lkf[i] == 0.0) { lk[i] = c == 1 ? pos[i] : fa[i]; lkf[i] = 1.0; }
                        p = lk[i];
                    } else if (c == 3) {
                        p = fa[i];
                    } else if (c == 4) {
                        p = pos[i] + fmin(fmax(fa[i] - pos[i], -fb[i]), fb[i]);
                    } else if (c == 5) {
                        p = fa[i] + fb[i] * L->alpha;
                    } else if (c == 6) {
                        p = fa[i] * servo[i];
                    }
                    p = pyclip(p, lo[i], hi[i]);
                }
                newpos[i] = p;
            }
            for (i = 0; i < N; i++) {
                if (faulty[i] != 0.0 && code[i] == 0.0) {  /* recovered: the servo resumes from the surface */
                    lkf[i] = 0.0;
                    servo[i] = newpos[i] = pos[i];
                }
                faulty[i] = code[i] != 0.0 ? 1.0 : 0.0;
            }
            for (i = 0; i < N; i++) pos[i] = newpos[i];
        }
    }
    {
        double T_cmd = pyclip(L->thr, 0.0, 1.0) * PAR(P_THRUST_MAX), *T = SL(thrust);
        double dt = PAR(P_TS) / (double)CFG(C_SUBSTEPS), next[12], cur[12], sum = 0.0;
        int n;
        T[0] = T[0] + (T_cmd - T[0]) * PAR(P_THRUST_FAC);
        memcpy(cur, s, sizeof cur);
        for (n = 0; n < CFG(C_SUBSTEPS); n++) {
            arg[0] = cur; arg[1] = SL(position); arg[2] = T; arg[3] = L->w_ned; arg[4] = L->g_ned; arg[5] = &dt;
            res[0] = next;
            call(L, F_PLANT, arg, res);
            memcpy(cur, next, sizeof cur);
        }
        for (i = 0; i < 12; i++) { sum += cur[i]; SL(s_candidate)[i] = cur[i]; }
        if (isfinite(sum)) memcpy(s, cur, sizeof cur);
        if (!isfinite(sum) || cur[COL(L_S_POS) + 2] >= 0.0 || fabs(cur[COL(L_S_EULER) + 1]) > PAR(P_THETA_MAX)) {
            SL(counters)[K_STOP_K] = (double)k;
            return EMMAE_LOOP_STOP_STATE;
        }
    }
    if (CFG(C_TURB)) {
        double V = L->V, h = L->h, span = PAR(P_SPAN), Ts = PAR(P_TS), xn[8];
        arg[0] = SL(wind_x); arg[1] = SL(n_wind) + r * 8; arg[2] = &V; arg[3] = &h; arg[4] = &span; arg[5] = &Ts;
        res[0] = xn;
        call(L, F_DRYDEN, arg, res);
        memcpy(SL(wind_x), xn, sizeof xn);
    }
    for (i = 0; i < N; i++) SL(u_prev)[i] = L->ucmd[i];
    return -1;
}

/* Run steps counters[k] .. k1 - 1 of the block (counters[phase] says where step k resumes:
 * 0 from the start, 3 after the sensing and FDI, 1 after the main QP, 2 after the twin's; qp_pending = 1 or 2 when the caller
 * has written the exact solution of the QP whose fallback was asked for into qp_delta).
 * Returns EMMAE_LOOP_DONE or the code of what the caller must do before calling again. */
int emmae_loop_run(emmae_loop *L) {
    double *cnt = SL(counters), *pending = SL(qp_pending);
    long k1 = (long)CFG(C_K1);
    int rc, N = CFG(C_N), i;
    while ((long)cnt[K_K] < k1) {
        long k = (long)cnt[K_K];
        if (cnt[K_PHASE] == 0.0) {
            if (CFG(C_HAS_FDI) && cnt[K_N_EVENTS] + N > CFG(C_EV_CAP)) return EMMAE_LOOP_EVENTS;
            rc = phase_sense(L, k);
            if (rc >= 0) return rc;
            cnt[K_PHASE] = 3.0;
        }
        if (cnt[K_PHASE] == 3.0) {
            if (injection_stale(L)) {
                cnt[K_STOP_K] = (double)k;
                return EMMAE_LOOP_INJECTION;
            }
            cnt[K_PHASE] = 1.0;
            rc = phase_allocate(L, k);
            if (rc >= 0) return rc;
        }
        if (cnt[K_PHASE] == 1.0) {
            if (pending[0] == 1.0) {
                for (i = 0; i < N; i++) L->delta[i] = SL(qp_delta)[i];
                pending[0] = 0.0;
            }
            cnt[K_PHASE] = 2.0;
            rc = phase_twin(L, k);
            if (rc >= 0) return rc;
        }
        if (pending[0] == 2.0) {
            for (i = 0; i < N; i++) if (L->fixed[i] != 0.0) L->ucmd[i] = SL(qp_delta)[i];
            pending[0] = 0.0;
        }
        cnt[K_PHASE] = 0.0;
        cnt[K_K] = (double)(k + 1);
        rc = phase_advance(L, k);
        if (rc >= 0) return rc;
    }
    return EMMAE_LOOP_DONE;
}
