/* Random inputs, NaN and Inf included, through the embeddable FDI: it must
 * never crash and never publish a non-finite or unnormalized probability.
 * Built with -fsanitize=address,undefined by tests/test_library.py, in double and single
 * (-DEMMAE_FLOAT) precision. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>

#include "emmae_fdi.h"

static unsigned long long state = 88172645463325252ULL;
static emmae_real uniform(void) { /* xorshift64 */
    state ^= state << 13;
    state ^= state >> 7;
    state ^= state << 17;
    return (emmae_real)(state >> 40) / (emmae_real)16777216.0; /* 24 bits: exact in float */
}

static emmae_real value(emmae_real scale) {
    emmae_real u = uniform();
    if (u < 0.002) return (emmae_real)NAN;
    if (u < 0.004) return (emmae_real)INFINITY;
    if (u < 0.006) return -(emmae_real)INFINITY;
    if (u < 0.008) return EMMAE_REAL_MAX / 2; /* finite, but no update survives it */
    return scale * (2 * uniform() - 1);
}

int main(int argc, char **argv) {
    static emmae_fdi f;
    emmae_settings s;
    long n = argc > 1 ? atol(argv[1]) : 1000000, k, processed = 0;
    emmae_real t = 0, y[5], u[EMMAE_NSURF], V, ex[EMMAE_NSURF];
    int i;
    emmae_default_settings(&s);
    s.supervisor = 1;
    if (emmae_init(&f, &s) != EMMAE_OK) return 3;
    for (k = 0; k < n; ++k) {
        const emmae_real *p;
        emmae_real sum = 0;
        t += uniform() < 0.001 ? (uniform() < 0.5 ? 0 : 1) : (emmae_real)0.01;
        for (i = 0; i < 5; ++i) y[i] = value(i < 3 ? 2 : (emmae_real)0.5);
        for (i = 0; i < EMMAE_NSURF; ++i) u[i] = value((emmae_real)0.4);
        V = uniform() < 0.01 ? value(50) : 15 + 30 * uniform();
        processed += emmae_step(&f, t, y, V, u) == 1;
        p = emmae_probabilities(&f);
        for (i = 0; i < EMMAE_NFILT; ++i) {
            if (!isfinite(p[i]) || p[i] < 0) { printf("bad probability at step %ld\n", k); return 1; }
            sum += p[i];
        }
        if ((sum > 1 ? sum - 1 : 1 - sum) > (sizeof(emmae_real) == sizeof(float) ? (emmae_real)1e-5 : (emmae_real)1e-9)) {
            printf("probabilities sum to %g at step %ld\n", (double)sum, k);
            return 1;
        }
        p = emmae_state_estimate(&f);
        for (i = 0; i < 5; ++i)
            if (!isfinite(p[i])) { printf("non-finite state estimate at step %ld\n", k); return 1; }
        emmae_excitation(&f, t, ex);
        for (i = 0; i < EMMAE_NSURF; ++i)
            if (!isfinite(ex[i])) { printf("bad excitation at step %ld\n", k); return 1; }
    }
    printf("%ld steps, %ld processed, %ld skipped\n", n, processed, emmae_skipped(&f));
    return 0;
}
