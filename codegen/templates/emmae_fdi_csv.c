/* emmae_fdi_csv.c -- CSV text of the FDI's table rows (see emmae_fdi.h), for replays and logging on
 * hosted targets; the FDI itself does not need this file. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "emmae_fdi.h"

/* One value as "%.12g" prints it (a float as the double it converts to), but NaN always as nan (printf may print -nan); 0 and 1, most of
 * the flags and the second stage, without a call of snprintf. */
static int format_value(emmae_real v, char *out) {
    const char *text = 0;
    if (isnan(v)) text = "nan";
    else if (isinf(v)) text = v > 0 ? "inf" : "-inf";
    else if (v == 0) text = signbit(v) ? "-0" : "0";
    else if (v == 1) text = "1";
    if (text) {
        size_t m = strlen(text);
        memcpy(out, text, m);
        return (int)m;
    }
    return snprintf(out, 32, "%.12g", (double)v);
}

long emmae_format_rows(const emmae_real *values, long n, int ncol, char *buf, long size) {
    char cell[32];
    long k, len = 0;
    int j, m;
    for (k = 0; k < n; ++k)
        for (j = 0; j < ncol; ++j) {
            m = format_value(values[(long)ncol * k + j], cell);
            if (len + m + 3 > size) return -1; /* the value, a comma or CR LF, the NUL */
            memcpy(buf + len, cell, (size_t)m);
            len += m;
            if (j + 1 < ncol) buf[len++] = ',';
            else buf[len++] = '\r', buf[len++] = '\n';
        }
    if (len + 1 > size) return -1;
    buf[len] = 0;
    return len;
}
