/* replay_example.c -- replay a flight log through the embeddable FDI.
 *
 *   ./replay_example LOG.csv [SETTINGS] > fdi.csv   the header and rows of emmae replay's fdi.csv
 *   ./replay_example LOG.csv [SETTINGS] --bench 20  time the replay (20 passes), ns per step
 *
 * LOG.csv: a header naming the columns of EMMAE_LOG_COLUMN_NAMES (t,p,q,r,alpha,beta,V and the
 * commanded deflections; any order, other columns ignored; SI, rad), then one row per sample; rows
 * whose first cell starts with '[' (units) and blank lines are skipped, a cell that is not a number
 * is NaN (cells are not quoted).  Row k is processed with the last finite commands before it, as in
 * emmae replay, through emmae_run_table; the output columns are EMMAE_TABLE_COLUMN_NAMES, formatted
 * by emmae_format_rows, so that on a log emmae replay's checks leave as it is (seconds, radians, no
 * time glitch) the two write the same fdi.csv.
 *
 * SETTINGS (emmae_settings fields by their names; the defaults are emmae_default_settings's, which
 * are emmae replay's):
 *   --NAME / --no-NAME      a flag: --supervisor, --no-supervisor, --second-fault, --no-second-fault
 *   --NAME VALUE            a number: --Ts 0.01, --cutoff 0.2, --high 0.6, --low 0.4, --trigger 0.05 ...
 *   --NAME V1,V2,...        a vector: --Rv 0.1,0.1,0.1,0.02,0.02
 * (in a name, '-' stands for '_': --second-fault sets second_fault).  emmae_init checks them.
 */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "emmae_fdi.h"

#define MAX_LINE 65536
#define MAX_COLS 1024
#define BENCH_ROWS 4096

static const char *log_names[EMMAE_LOG_NCOL] = EMMAE_LOG_COLUMN_NAMES;
static const char *table_names[EMMAE_TABLE_NCOL] = EMMAE_TABLE_COLUMN_NAMES;
static emmae_settings settings;
static emmae_fdi fdi;

typedef struct {
    const char *name;
    int *flag;     /* a bool setting, or */
    emmae_real *value; /* a number or vector of size entries */
    int size;
} option;

static const option options[] = {
@SETTINGS_OPTIONS@
    {0, 0, 0, 0}
};

static int same_name(const char *arg, const char *name) {
    for (; *arg && *name; ++arg, ++name)
        if (*arg != *name && !(*arg == '-' && *name == '_')) return 0;
    return *arg == 0 && *name == 0;
}

/* Returns how many arguments the option at argv[0] took, or 0 if it is not one. */
static int parse_option(int argc, char **argv) {
    const char *a = argv[0] + 2;
    int no = strncmp(a, "no-", 3) == 0, i, j;
    for (i = 0; options[i].name; ++i) {
        const option *o = &options[i];
        if (o->flag && same_name(no ? a + 3 : a, o->name)) {
            *o->flag = !no;
            return 1;
        }
        if (o->value && same_name(a, o->name)) {
            char *s, *end;
            if (argc < 2) return 0;
            s = argv[1];
            for (j = 0; j < o->size; ++j) {
                o->value[j] = (emmae_real)strtod(s, &end);
                if (end == s || (j + 1 < o->size ? *end != ',' : *end != 0)) return 0;
                s = end + 1;
            }
            return 2;
        }
    }
    return 0;
}

/* A cell as a number: the whole cell (spaces around it allowed), else NaN. */
static emmae_real cell_value(const char *s, const char *stop) {
    char *end;
    double v;
    while (s < stop && (*s == ' ' || *s == '\t')) ++s;
    if (s == stop) return (emmae_real)NAN;
    v = strtod(s, &end);
    if (end == s || end > stop) return (emmae_real)NAN;
    while (end < stop && (*end == ' ' || *end == '\t' || *end == '\r' || *end == '\n')) ++end;
    return end == stop ? (emmae_real)v : (emmae_real)NAN;
}

/* Splits line at commas into cells; returns their number. */
static int split(char *line, char **start, char **stop) {
    int n = 0;
    char *s = line;
    for (;;) {
        char *c = strchr(s, ',');
        if (n == MAX_COLS) return n;
        start[n] = s;
        stop[n] = c ? c : s + strlen(s);
        ++n;
        if (!c) return n;
        s = c + 1;
    }
}

typedef struct {
    FILE *fh;
    int idx[EMMAE_LOG_NCOL];
    char line[MAX_LINE];
} log_file;

static int open_log(log_file *lf, const char *path) {
    char *start[MAX_COLS], *stop[MAX_COLS];
    int n, c, k;
    lf->fh = fopen(path, "r");
    if (!lf->fh) { fprintf(stderr, "cannot open %s\n", path); return -1; }
    if (!fgets(lf->line, MAX_LINE, lf->fh)) { fprintf(stderr, "%s: empty log\n", path); return -1; }
    lf->line[strcspn(lf->line, "\r\n")] = 0;
    n = split(lf->line, start, stop);
    for (k = 0; k < n; ++k) {
        while (start[k] < stop[k] && *start[k] == ' ') ++start[k];
        while (stop[k] > start[k] && stop[k][-1] == ' ') --stop[k];
        *stop[k] = 0;
    }
    for (c = 0; c < EMMAE_LOG_NCOL; ++c) {
        lf->idx[c] = -1;
        for (k = n - 1; k >= 0; --k)
            if (strcmp(start[k], log_names[c]) == 0) lf->idx[c] = k;
        if (lf->idx[c] < 0) { fprintf(stderr, "%s: missing column %s\n", path, log_names[c]); return -1; }
    }
    return 0;
}

/* The next data row; returns 1, 0 at the end of the log, -1 for a line too long. */
static int next_row(log_file *lf, emmae_real row[EMMAE_LOG_NCOL]) {
    char *start[MAX_COLS], *stop[MAX_COLS];
    int n, c;
    while (fgets(lf->line, MAX_LINE, lf->fh)) {
        char *s = lf->line;
        if (!strchr(s, '\n') && !feof(lf->fh)) return -1;
        s[strcspn(s, "\r\n")] = 0;
        while (*s == ' ' || *s == '\t') ++s;
        if (*s == 0 || *s == '[') continue;
        n = split(lf->line, start, stop);
        for (c = 0; c < EMMAE_LOG_NCOL; ++c)
            row[c] = lf->idx[c] < n ? cell_value(start[lf->idx[c]], stop[lf->idx[c]]) : (emmae_real)NAN;
        return 1;
    }
    return 0;
}

static int replay(log_file *lf) {
    emmae_real row[EMMAE_LOG_NCOL], table[EMMAE_TABLE_NCOL];
    char text[EMMAE_CSV_CHARS(EMMAE_TABLE_NCOL) + 1];
    int c, r;
    for (c = 0; c < EMMAE_TABLE_NCOL; ++c) printf("%s%s", table_names[c], c + 1 < EMMAE_TABLE_NCOL ? "," : "\r\n");
    while ((r = next_row(lf, row)) == 1)
        if (emmae_run_table(&fdi, 1, row, table, 0) == 1) {
            emmae_format_rows(table, 1, EMMAE_TABLE_NCOL, text, (long)sizeof text);
            fputs(text, stdout);
        }
    return r;
}

static int bench(log_file *lf, int passes) {
    emmae_real *rows = 0, *table = malloc(sizeof(emmae_real) * EMMAE_TABLE_NCOL * BENCH_ROWS);
    long n = 0, cap = 0, k, read;
    int j, r;
    clock_t c0;
    for (;;) {
        if (n == cap) {
            emmae_real *more = realloc(rows, sizeof(emmae_real) * EMMAE_LOG_NCOL * (size_t)(cap = 2 * cap + 1024));
            if (!more) { free(rows); free(table); return -1; }
            rows = more;
        }
        if ((r = next_row(lf, rows + EMMAE_LOG_NCOL * n)) != 1) break;
        ++n;
    }
    if (r < 0 || !table || n == 0) { free(rows); free(table); return -1; }
    c0 = clock();
    for (j = 0; j < passes; ++j) {
        emmae_init(&fdi, &settings);
        for (k = 0; k < n; k += read) {
            long m = n - k < BENCH_ROWS ? n - k : BENCH_ROWS;
            emmae_run_table(&fdi, m, rows + EMMAE_LOG_NCOL * k, table, &read);
        }
    }
    printf("%.1f ns per step over %ld steps x %d passes\n",
           (double)(clock() - c0) / CLOCKS_PER_SEC / ((double)n * passes) / (double)1e-9, n, passes);
    free(rows);
    free(table);
    return 0;
}

int main(int argc, char **argv) {
    log_file lf;
    int passes = 0, i, r;
    if (argc < 2 || argv[1][0] == '-') {
        fprintf(stderr, "usage: %s LOG.csv [--supervisor|--no-supervisor ...] [--NAME VALUE ...] [--bench PASSES]\n",
                argv[0]);
        return 2;
    }
    emmae_default_settings(&settings);
    for (i = 2; i < argc; i += r) {
        if (strcmp(argv[i], "--bench") == 0 && i + 1 < argc && (passes = atoi(argv[i + 1])) > 0) {
            r = 2;
            continue;
        }
        r = strncmp(argv[i], "--", 2) == 0 ? parse_option(argc - i, argv + i) : 0;
        if (!r) { fprintf(stderr, "unknown option or bad value: %s\n", argv[i]); return 2; }
    }
    if (emmae_init(&fdi, &settings) != EMMAE_OK) { fprintf(stderr, "emmae_init rejected the settings\n"); return 2; }
    if (open_log(&lf, argv[1]) != 0) return 2;
    r = passes ? bench(&lf, passes) : replay(&lf);
    fclose(lf.fh);
    if (r < 0) { fprintf(stderr, "%s: a line longer than %d characters, or no data row\n", argv[1], MAX_LINE); return 2; }
    return 0;
}
