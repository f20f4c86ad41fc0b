/* emmae_fdi_csv.c -- CSV text of the FDI's table rows (see emmae_fdi.h), for replays and logging on
 * hosted targets; the FDI itself does not need this file. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "emmae_fdi.h"

#if defined(__SIZEOF_INT128__)
__extension__ typedef unsigned __int128 u128;

/* The 12 significant digits of v > 0 as printf's "%.12g" rounds them (the exact binary value,
 * ties to even): *digits in [1e11, 1e12) and the decimal exponent *exp10 of the first one.
 * Returns 0 outside 1e-11 <= v < 1e12, where snprintf does it. */
static int digits12(double v, unsigned long long *digits, int *exp10) {
    static const unsigned long long pow5[23] = {
        1ULL, 5ULL, 25ULL, 125ULL, 625ULL, 3125ULL, 15625ULL, 78125ULL, 390625ULL, 1953125ULL, 9765625ULL,
        48828125ULL, 244140625ULL, 1220703125ULL, 6103515625ULL, 30517578125ULL, 152587890625ULL,
        762939453125ULL, 3814697265625ULL, 19073486328125ULL, 95367431640625ULL, 476837158203125ULL,
        2384185791015625ULL};
    int e, E, pass;
    unsigned long long m = (unsigned long long)ldexp(frexp(v, &e), 53); /* v = m 2^(e - 53), exactly */
    E = (int)floor((e - 1) * 0.30102999566398120);                     /* log10(v), or one less */
    for (pass = 0; pass < 3; ++pass) {
        int s = 11 - E, k;
        u128 x, n;
        if (s < 0 || s > 22) return 0;
        x = (u128)m * pow5[s]; /* v 10^s = x 2^k, x < 2^105 */
        k = e - 53 + s;
        if (k >= 0 || k <= -127) return 0;
        n = x >> -k;
        {
            u128 rem = x & ((((u128)1) << -k) - 1), half = ((u128)1) << (-k - 1);
            if (rem > half || (rem == half && (n & 1))) ++n;
        }
        if (n < 100000000000ULL) --E;
        else if (n >= 1000000000000ULL) ++E;
        else {
            *digits = (unsigned long long)n;
            *exp10 = E;
            return 1;
        }
    }
    return 0;
}

/* digits (12 of them) with exponent x, as "%.12g" lays them out. */
static int layout(int negative, unsigned long long digits, int x, char *out) {
    char d[12];
    int i, len = 0, nd = 12, a;
    for (i = 11; i >= 0; --i) {
        d[i] = (char)('0' + (int)(digits % 10));
        digits /= 10;
    }
    while (nd > 1 && d[nd - 1] == '0') --nd; /* no trailing zeros */
    if (negative) out[len++] = '-';
    if (x >= 0 && x < 12) {
        for (i = 0; i <= x; ++i) out[len++] = d[i];
        if (nd > x + 1) out[len++] = '.';
        for (i = x + 1; i < nd; ++i) out[len++] = d[i];
    } else if (x < 0 && x >= -4) {
        out[len++] = '0';
        out[len++] = '.';
        for (i = 0; i < -x - 1; ++i) out[len++] = '0';
        for (i = 0; i < nd; ++i) out[len++] = d[i];
    } else {
        out[len++] = d[0];
        if (nd > 1) out[len++] = '.';
        for (i = 1; i < nd; ++i) out[len++] = d[i];
        out[len++] = 'e';
        out[len++] = x < 0 ? '-' : '+';
        a = x < 0 ? -x : x;
        if (a >= 100) out[len++] = (char)('0' + a / 100);
        out[len++] = (char)('0' + a / 10 % 10);
        out[len++] = (char)('0' + a % 10);
    }
    return len;
}
#endif

/* One value as "%.12g" prints it (a float as the double it converts to), but NaN always as nan
 * (printf may print -nan); the common magnitudes without snprintf, in exact integer arithmetic. */
static int format_value(emmae_real value, char *out) {
    const char *text = 0;
    double v = (double)value;
    if (isnan(v)) text = "nan";
    else if (isinf(v)) text = v > 0 ? "inf" : "-inf";
    else if (v == 0) text = signbit(v) ? "-0" : "0";
    else if (v == 1) text = "1";
    if (text) {
        size_t m = strlen(text);
        memcpy(out, text, m);
        return (int)m;
    }
#if defined(__SIZEOF_INT128__)
    {
        unsigned long long digits;
        int x;
        if (digits12(v < 0 ? -v : v, &digits, &x)) return layout(v < 0, digits, x, out);
    }
#endif
    return snprintf(out, 32, "%.12g", v);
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
