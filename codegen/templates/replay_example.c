/* replay_example.c -- replay a flight log through the embeddable FDI.
 *
 *   ./replay_example LOG.csv > fdi.csv        one output row per processed sample
 *   ./replay_example LOG.csv --bench 20       time the replay (20 passes), ns per step
 *
 * LOG.csv: header naming t,p,q,r,alpha,beta,V,da1,da2,de1,de2,dr (any order; SI, rad;
 * commanded deflections).  Row k is processed with row k-1's commands, as in emmae replay.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "emmae_fdi.h"

#define MAX_ROWS 2000000
#define NCOL 12

static const char *names[NCOL] = {"t", "p", "q", "r", "alpha", "beta", "V", "da1", "da2", "de1", "de2", "dr"};
static double rows[MAX_ROWS][NCOL];
static emmae_fdi fdi;

static long read_log(const char *path) {
    char line[8192];
    int idx[NCOL], ncols = 0, c, k;
    long n = 0;
    char *tok, *cols[256];
    FILE *fh = fopen(path, "r");
    if (!fh) return -1;
    if (!fgets(line, sizeof line, fh)) { fclose(fh); return -1; }
    line[strcspn(line, "\r\n")] = 0;
    for (tok = strtok(line, ","); tok && ncols < 256; tok = strtok(NULL, ",")) cols[ncols++] = tok;
    for (c = 0; c < NCOL; ++c) {
        idx[c] = -1;
        for (k = 0; k < ncols; ++k)
            if (strcmp(cols[k], names[c]) == 0) idx[c] = k;
        if (idx[c] < 0) { fprintf(stderr, "missing column %s\n", names[c]); fclose(fh); return -2; }
    }
    while (n < MAX_ROWS && fgets(line, sizeof line, fh)) {
        double vals[256];
        int m = 0;
        char *s = line, *end;
        if (line[0] == '[') continue;
        while (m < 256) {
            vals[m] = strtod(s, &end);
            if (end == s) vals[m] = NAN;
            m++;
            s = strchr(end, ',');
            if (!s) break;
            s++;
        }
        for (c = 0; c < NCOL; ++c) rows[n][c] = idx[c] < m ? vals[idx[c]] : NAN;
        n++;
    }
    fclose(fh);
    return n;
}

static void run(long n, int print) {
    emmae_settings s;
    double u_prev[EMMAE_NSURF] = {0};
    long k;
    int i;
    emmae_default_settings(&s);
    emmae_init(&fdi, &s);
    for (k = 0; k < n; ++k) {
        int ok = emmae_step(&fdi, rows[k][0], &rows[k][1], rows[k][6], u_prev);
        if (ok == 1 && print) {
            const double *p = emmae_probabilities(&fdi), *x = emmae_state_estimate(&fdi);
            printf("%.12g", rows[k][0]);
            for (i = 0; i < EMMAE_NFILT; ++i) printf(",%.12g", p[i]);
            for (i = 0; i < EMMAE_NSURF; ++i) printf(",%d", emmae_declared(&fdi, i));
            for (i = 0; i < EMMAE_NSURF; ++i) printf(",%.12g", emmae_estimate(&fdi, i));
            for (i = 0; i < 5; ++i) printf(",%.12g", x[i]);
            printf("\n");
        }
        for (i = 0; i < EMMAE_NSURF; ++i)
            if (isfinite(rows[k][7 + i])) u_prev[i] = rows[k][7 + i];
    }
}

int main(int argc, char **argv) {
    long n;
    if (argc < 2) { fprintf(stderr, "usage: %s LOG.csv [--bench PASSES]\n", argv[0]); return 2; }
    n = read_log(argv[1]);
    if (n <= 0) { fprintf(stderr, "cannot read %s\n", argv[1]); return 2; }
    if (argc >= 4 && strcmp(argv[2], "--bench") == 0) {
        int passes = atoi(argv[3]), j;
        clock_t c0 = clock();
        for (j = 0; j < passes; ++j) run(n, 0);
        printf("%.1f ns per step over %ld steps x %d passes\n",
               1e9 * (double)(clock() - c0) / CLOCKS_PER_SEC / ((double)n * passes), n, passes);
        return 0;
    }
    run(n, 1);
    return 0;
}
