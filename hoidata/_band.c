/* The batched solver's banded Cholesky in single precision (hoidata/cband.py).

   A symmetric positive definite matrix A (n x n) of bandwidth u is stored by rows in
   blocks of KB rows: row i holds the columns [b, b + w) of A's upper triangle, where
   b = KB * (i / KB) is the first row of its block, so that the KB rows of a block share
   their columns and the update of one block by another is a dense product. Entries left
   of the diagonal (the first i - b of a row) are scratch: written, never read. w is a
   multiple of 8 and at least u + KB; the rows are padded to a multiple of KB.

   The factorization is right-looking by blocks of KB rows: the block's own KB x w panel
   is factored row by row, then every later block within the band is updated by the
   panel, four rows and sixteen columns at a time. The arithmetic is explicit in 8-wide
   vectors (GCC's and Clang's vector extensions), in a fixed order: the results do not
   depend on how the compiler schedules it. */

#include <math.h>
#include <string.h>

#define KB 8

typedef float v8 __attribute__((vector_size(32), aligned(4)));

static inline v8 ld(const float *p) { return *(const v8 *)p; }
static inline void st(float *p, v8 v) { *(v8 *)p = v; }
static inline v8 bc(float s) { return (v8){s, s, s, s, s, s, s, s}; }

/* Rows needed for n unknowns, and the row width for bandwidth u. */
long vaic_band_rows(long n) { return (n + KB - 1) / KB * KB; }
long vaic_band_width(long u) { return (u + KB + 7) / 8 * 8; }

/* Rows t nv .. (t + 1) nv - 1 of the batched solver's normal equations, in R of row
   width w: the upper triangle of hess[t] (nv x nv, row-major doubles) plus diag[t] on its
   diagonal, and accel_w (D^T D kron I), for D the second difference in time over t_count
   frames, bandwidth u = 2 nv. */
static void assemble_frame(float *R, long w, const double *hess, const double *diag,
                           long t, long t_count, long nv, double accel_w)
{
    memset(R + t * nv * w, 0, sizeof(float) * (size_t)(nv * w));
    double d0 = 0.0, d1 = 0.0;
    int smooth = t_count >= 3 && accel_w > 0.0;
    if (smooth) { /* D^T D: 1, 5, 6, ..., 6, 5, 1 on the diagonal, -2, -4, ..., -4, -2 beside */
        d0 = (t <= t_count - 3) + 4.0 * (t >= 1 && t <= t_count - 2) + (t >= 2);
        d1 = t <= t_count - 2 ? -2.0 * (t <= t_count - 3) - 2.0 * (t >= 1) : 0.0;
    }
    const double *h = hess + t * nv * nv;
    for (long a = 0; a < nv; a++) {
        long i = t * nv + a;
        float *row = R + i * w + (i % KB) - i; /* row[j]: A[i, j] */
        row[i] = (float)((double)(float)(accel_w * d0) + (h[a * nv + a] + diag[t * nv + a]));
        for (long b = a + 1; b < nv; b++) row[t * nv + b] = (float)h[a * nv + b];
        if (smooth && t + 1 < t_count) row[i + nv] = (float)(accel_w * d1);
        if (smooth && t + 2 < t_count) row[i + 2 * nv] = (float)accel_w;
    }
}

/* One block of the factorization: rows j0 .. j0 + KB - 1 become U's, and the later rows
   within the band are updated by them. Returns -1, or the row whose pivot is not
   positive. */
static long factor_block(float *R, long j0, long n, long u, long w)
{
    {
        long kb = n - j0 < KB ? n - j0 : KB;
        float *P = R + j0 * w;
        for (long k = 0; k < kb; k++) {
            float *pj = P + k * w;
            float piv = pj[k];
            if (!(piv > 0.0f)) return j0 + k;
            float s = sqrtf(piv);
            v8 inv = bc(1.0f / s);
            for (long x = 0; x < w; x += 8) st(pj + x, ld(pj + x) * inv);
            pj[k] = s;
            for (long k2 = k + 1; k2 < kb; k2++) {
                float *pi = P + k2 * w;
                v8 c = bc(pj[k2]);
                for (long x = 0; x < w; x += 8) st(pi + x, ld(pi + x) - c * ld(pj + x));
            }
        }
        long end = j0 + KB + u < n ? j0 + KB + u : n;
        for (long b = j0 + KB; b < end; b += KB) {
            long sh = b - j0, len = w - sh;
            for (long r = 0; r < KB; r += 4) {
                const float *c = P + sh + r; /* c[k * w + q]: U[j0 + k, b + r + q] */
                float *r0 = R + (b + r) * w, *r1 = r0 + w, *r2 = r1 + w, *r3 = r2 + w;
                long x = 0;
                for (; x + 16 <= len; x += 16) {
                    v8 a0 = ld(r0 + x), a1 = ld(r1 + x), a2 = ld(r2 + x), a3 = ld(r3 + x);
                    v8 e0 = ld(r0 + x + 8), e1 = ld(r1 + x + 8), e2 = ld(r2 + x + 8),
                       e3 = ld(r3 + x + 8);
                    for (long k = 0; k < KB; k++) {
                        const float *pk = P + k * w + sh + x;
                        v8 p = ld(pk), q = ld(pk + 8);
                        v8 s0 = bc(c[k * w]), s1 = bc(c[k * w + 1]), s2 = bc(c[k * w + 2]),
                           s3 = bc(c[k * w + 3]);
                        a0 -= s0 * p; a1 -= s1 * p; a2 -= s2 * p; a3 -= s3 * p;
                        e0 -= s0 * q; e1 -= s1 * q; e2 -= s2 * q; e3 -= s3 * q;
                    }
                    st(r0 + x, a0); st(r1 + x, a1); st(r2 + x, a2); st(r3 + x, a3);
                    st(r0 + x + 8, e0); st(r1 + x + 8, e1); st(r2 + x + 8, e2);
                    st(r3 + x + 8, e3);
                }
                for (; x < len; x += 8) {
                    v8 a0 = ld(r0 + x), a1 = ld(r1 + x), a2 = ld(r2 + x), a3 = ld(r3 + x);
                    for (long k = 0; k < KB; k++) {
                        v8 p = ld(P + k * w + sh + x);
                        a0 -= bc(c[k * w]) * p; a1 -= bc(c[k * w + 1]) * p;
                        a2 -= bc(c[k * w + 2]) * p; a3 -= bc(c[k * w + 3]) * p;
                    }
                    st(r0 + x, a0); st(r1 + x, a1); st(r2 + x, a2); st(r3 + x, a3);
                }
            }
        }
    }
    return -1;
}

/* R := U (U^T U = A) in place, R (vaic_band_rows(n), w) holding A. Returns -1, or the
   row whose pivot is not positive. */
long vaic_band_factor(float *R, long n, long u, long w)
{
    for (long j0 = 0; j0 < n; j0 += KB) {
        long bad = factor_block(R, j0, n, u, w);
        if (bad >= 0) return bad;
    }
    return -1;
}

/* y (n + w floats, zero past n) := x with U^T U x = y, for R the factor U. */
void vaic_band_solve(const float *R, long n, long u, long w, float *y);

/* The batched solver's step: y (n + w floats, n = t_count nv, zero past n) := x with
   A x = y for A the normal equations of `assemble_frame`, assembled into R
   (vaic_band_rows(n), w) a few frames ahead of the factorization (so that the rows it
   works on stay in the cache) and factored there. Returns -1, or the row whose pivot is
   not positive. */
long vaic_band_step(float *R, long w, const double *hess, const double *diag,
                    long t_count, long nv, double accel_w, float *y)
{
    long n = t_count * nv, u = 2 * nv, rows = vaic_band_rows(n), t = 0;
    memset(R + n * w, 0, sizeof(float) * (size_t)((rows - n) * w)); /* padding */
    for (long j0 = 0; j0 < n; j0 += KB) {
        while (t < t_count && t * nv < j0 + 2 * KB + u)
            assemble_frame(R, w, hess, diag, t++, t_count, nv, accel_w);
        long bad = factor_block(R, j0, n, u, w);
        if (bad >= 0) return bad;
    }
    vaic_band_solve(R, n, u, w, y);
    return -1;
}

void vaic_band_solve(const float *R, long n, long u, long w, float *y)
{
    long nvec = (u + 7) / 8; /* 8-wide pieces covering 1 .. u past the diagonal, inside
                                the row: (j % KB) + 8 nvec < w */
    for (long j = 0; j < n; j++) {
        const float *rj = R + j * w + (j % KB) + 1;
        float yj = y[j] / rj[-1];
        y[j] = yj;
        v8 c = bc(yj);
        float *yd = y + j + 1;
        for (long v = 0; v < nvec; v++) st(yd + 8 * v, ld(yd + 8 * v) - c * ld(rj + 8 * v));
    }
    for (long j = n - 1; j >= 0; j--) {
        const float *rj = R + j * w + (j % KB) + 1;
        const float *yd = y + j + 1;
        v8 acc = bc(0.0f);
        for (long v = 0; v < nvec; v++) acc += ld(rj + 8 * v) * ld(yd + 8 * v);
        float s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        y[j] = (y[j] - s) / rj[-1];
    }
}
