/* CPU kernels of the SDF field's fused MLP head (unipad/ops/field_mlp.py compiles and loads this file).
 *
 * One call runs the whole head for rows [r0, r1): SDF MLP (Softplus(beta) layers), its analytic normal
 * n = J g / scale + P^T d_0 and the RGB MLP (ReLU layers, sigmoid out); the backward recomputes the
 * forward block by block and then runs the hand-written backward of unipad/ops/fused_mlp.py (second-order
 * terms of the normal included). Rows go in blocks of BR, transposed to [unit][BR] so that every loop
 * runs over BR contiguous rows (vectorised, trip count fixed: a tail block is zero-padded and its
 * gradients are exactly zero). exp and log1p are written out as polynomials so that they vectorise.
 *
 * Parameters arrive as one concatenated buffer in the order of FusedFieldFn:
 *   M [Q, C], b [Q], P [W, 3], H_0..H_{nh-2} [W, W], H_{nh-1} [O, W],
 *   (rgb) Mf [Qr, C], Mu [Qr, U], c [Qr], Pr [w0r, 3], Hr_0..Hr_{nr-2} [Wr, Wr], Hr_{nr-1} [3, Wr]
 * with Q = nh W + O, Qr = nr Wr + 3, w0r = Wr (3 if nr = 0), U = 6 + (O - 1). Requires nh >= 1.
 * dims = (C, W, O, nh, Wr, nr, U, rgb, normals, P) with P the parameter count. Parameter gradients are summed
 * per SIMD lane over the call's blocks, then added to dprm (same layout; one buffer per calling thread).
 * Every function exists for float (suffix _f32) and double (_f64); this file includes itself once per type.
 */
#ifndef FM_T
#define _POSIX_C_SOURCE 200112L /* posix_memalign */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define BR 64

/* exp(x) for x <= 0 (clamped at -700: the result is used next to 1). Cody-Waite reduction, Taylor 13. */
static inline double fm_exp_f64(double x) {
    x = x < -700.0 ? -700.0 : x;
    const double magic = 6755399441055744.0; /* 1.5 * 2^52: adding it rounds to an integer */
    const double y = x * 1.4426950408889634 + magic;
    const double k = y - magic;
    double r = x - k * 6.93147180369123816490e-01;
    r = r - k * 1.90821492927058770002e-10;
    double p = 1.0 / 6227020800.0;
    p = p * r + 1.0 / 479001600.0;
    p = p * r + 1.0 / 39916800.0;
    p = p * r + 1.0 / 3628800.0;
    p = p * r + 1.0 / 362880.0;
    p = p * r + 1.0 / 40320.0;
    p = p * r + 1.0 / 5040.0;
    p = p * r + 1.0 / 720.0;
    p = p * r + 1.0 / 120.0;
    p = p * r + 1.0 / 24.0;
    p = p * r + 1.0 / 6.0;
    p = p * r + 0.5;
    p = p * r + 1.0;
    p = p * r + 1.0;
    int64_t bits;
    memcpy(&bits, &y, 8);
    bits = (bits - 0x4338000000000000LL + 1023) << 52;
    double sc;
    memcpy(&sc, &bits, 8);
    return p * sc;
}

static inline float fm_exp_f32(float x) {
    x = x < -87.0f ? -87.0f : x;
    const float magic = 12582912.0f; /* 1.5 * 2^23 */
    const float y = x * 1.44269504f + magic;
    const float k = y - magic;
    float r = x - k * 0.693145751953125f;
    r = r - k * 1.428606765330187045e-06f;
    float p = 1.0f / 5040.0f;
    p = p * r + 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    int32_t bits;
    memcpy(&bits, &y, 4);
    bits = (bits - 0x4B400000 + 127) << 23;
    float sc;
    memcpy(&sc, &bits, 4);
    return p * sc;
}

/* log(1 + t) for t in [0, 1]: 2 atanh(w) series, |w| <= 0.172 after the reduction t > sqrt(2) - 1. */
static inline double fm_log1p_f64(double t) {
    const int big = t > 0.41421356237309503;
    const double w = (big ? t - 1.0 : t) / (big ? t + 3.0 : t + 2.0); /* one division: if-converted */
    const double w2 = w * w;
    double p = 1.0 / 21.0;
    p = p * w2 + 1.0 / 19.0;
    p = p * w2 + 1.0 / 17.0;
    p = p * w2 + 1.0 / 15.0;
    p = p * w2 + 1.0 / 13.0;
    p = p * w2 + 1.0 / 11.0;
    p = p * w2 + 1.0 / 9.0;
    p = p * w2 + 1.0 / 7.0;
    p = p * w2 + 1.0 / 5.0;
    p = p * w2 + 1.0 / 3.0;
    p = p * w2 + 1.0;
    return 2.0 * w * p + (big ? 0.69314718055994531 : 0.0);
}

static inline float fm_log1p_f32(float t) {
    const int big = t > 0.41421356f;
    const float w = (big ? t - 1.0f : t) / (big ? t + 3.0f : t + 2.0f);
    const float w2 = w * w;
    float p = 1.0f / 9.0f;
    p = p * w2 + 1.0f / 7.0f;
    p = p * w2 + 1.0f / 5.0f;
    p = p * w2 + 1.0f / 3.0f;
    p = p * w2 + 1.0f;
    return 2.0f * w * p + (big ? 0.69314718f : 0.0f);
}

#define FM_T double
#define FM_S(name) name##_f64
#define FM_EXP fm_exp_f64
#define FM_LOG1P fm_log1p_f64
#include "field_mlp_kernels.c" /* this file again, for the next type */
#undef FM_T
#undef FM_S
#undef FM_EXP
#undef FM_LOG1P

#define FM_T float
#define FM_S(name) name##_f32
#define FM_EXP fm_exp_f32
#define FM_LOG1P fm_log1p_f32
#include "field_mlp_kernels.c" /* this file again, for the next type */

#else /* ---------------------------------------------------------------- per-type body */
#define T FM_T

/* One SIMD register of T (GCC / Clang vector extension; split into narrower registers where the CPU has them
 * narrower). Every [unit][BR] scratch row starts on a 32-byte boundary, so rows are read as NV whole vectors. */
typedef T FM_S(vec) __attribute__((vector_size(32)));
#define V FM_S(vec)
#define VL ((int64_t)(32 / sizeof(T)))
#define NV (BR / VL)

/* out[i][:] += sum_k A[i * lda + k] X[k][:] for i < m, k < n */
static void FM_S(mm_acc)(T *restrict out, const T *restrict A, int64_t lda, const T *restrict X, int64_t m,
                         int64_t n) {
    for (int64_t i = 0; i < m; ++i) {
        T *o = out + i * BR;
        const T *a = A + i * lda;
        int64_t k = 0;
        for (; k + 4 <= n; k += 4) {
            const T a0 = a[k], a1 = a[k + 1], a2 = a[k + 2], a3 = a[k + 3];
            const T *x0 = X + k * BR, *x1 = x0 + BR, *x2 = x1 + BR, *x3 = x2 + BR;
            for (int r = 0; r < BR; ++r) o[r] += a0 * x0[r] + a1 * x1[r] + a2 * x2[r] + a3 * x3[r];
        }
        for (; k < n; ++k) {
            const T ak = a[k];
            const T *x0 = X + k * BR;
            for (int r = 0; r < BR; ++r) o[r] += ak * x0[r];
        }
    }
}

/* out[k][:] += sum_i A[i * lda + k] X[i][:] for k < n, i < m   (A^T X) */
static void FM_S(mtm_acc)(T *restrict out, const T *restrict A, int64_t lda, const T *restrict X, int64_t m,
                          int64_t n) {
    for (int64_t k = 0; k < n; ++k) {
        T *o = out + k * BR;
        int64_t i = 0;
        for (; i + 4 <= m; i += 4) {
            const T a0 = A[i * lda + k], a1 = A[(i + 1) * lda + k], a2 = A[(i + 2) * lda + k],
                    a3 = A[(i + 3) * lda + k];
            const T *x0 = X + i * BR, *x1 = x0 + BR, *x2 = x1 + BR, *x3 = x2 + BR;
            for (int r = 0; r < BR; ++r) o[r] += a0 * x0[r] + a1 * x1[r] + a2 * x2[r] + a3 * x3[r];
        }
        for (; i < m; ++i) {
            const T ai = A[i * lda + k];
            const T *x0 = X + i * BR;
            for (int r = 0; r < BR; ++r) o[r] += ai * x0[r];
        }
    }
}

/* Parameter gradients are accumulated per SIMD lane ("lanes": one vector per parameter) over all blocks of a
 * call and summed across lanes once at its end: no horizontal sum per block and row pair. */

/* dL[i * lda + k] += sum_r Y[i][r] X[k][r] (lane-wise) for i < m, k < n; tiles of 2 x 4 in registers */
static void FM_S(outer_acc)(V *restrict dL, int64_t lda, const T *restrict Y, const T *restrict X, int64_t m,
                            int64_t n) {
    const V *Yv = (const V *)Y, *Xv = (const V *)X;
    const int64_t m2 = m & ~(int64_t)1, n4 = n & ~(int64_t)3;
    for (int64_t i = 0; i < m2; i += 2)
        for (int64_t k = 0; k < n4; k += 4) {
            V *d0 = dL + i * lda + k, *d1 = d0 + lda;
            V s00 = d0[0], s01 = d0[1], s02 = d0[2], s03 = d0[3], s10 = d1[0], s11 = d1[1], s12 = d1[2], s13 = d1[3];
            const V *y0 = Yv + i * NV, *y1 = y0 + NV, *x0 = Xv + k * NV, *x1 = x0 + NV, *x2 = x1 + NV, *x3 = x2 + NV;
            for (int64_t v = 0; v < NV; ++v) {
                const V a = y0[v], b = y1[v], p = x0[v], q = x1[v], r = x2[v], t = x3[v];
                s00 += a * p, s01 += a * q, s02 += a * r, s03 += a * t;
                s10 += b * p, s11 += b * q, s12 += b * r, s13 += b * t;
            }
            d0[0] = s00, d0[1] = s01, d0[2] = s02, d0[3] = s03, d1[0] = s10, d1[1] = s11, d1[2] = s12, d1[3] = s13;
        }
    /* edges: the last row when m is odd, the last n % 4 columns */
    for (int64_t i = 0; i < m; ++i)
        for (int64_t k = (i < m2 ? n4 : 0); k < n; ++k) {
            const V *y = Yv + i * NV, *x = Xv + k * NV;
            V s = dL[i * lda + k];
            for (int64_t v = 0; v < NV; ++v) s += y[v] * x[v];
            dL[i * lda + k] = s;
        }
}

/* dL[j] += sum_r Y[j][r] (lane-wise) for j < m */
static void FM_S(rowsum_acc)(V *restrict dL, const T *restrict Y, int64_t m) {
    const V *Yv = (const V *)Y;
    for (int64_t j = 0; j < m; ++j) {
        V s = dL[j];
        for (int64_t v = 0; v < NV; ++v) s += Yv[j * NV + v];
        dL[j] = s;
    }
}

/* dst[k][r] = src[(r0 + r) * w + k] for r < nb, 0 for the padding rows */
static void FM_S(load_t)(T *restrict dst, const T *restrict src, int64_t w, int64_t r0, int64_t nb) {
    for (int64_t k = 0; k < w; ++k) {
        T *d = dst + k * BR;
        for (int64_t r = 0; r < nb; ++r) d[r] = src[(r0 + r) * w + k];
        for (int64_t r = nb; r < BR; ++r) d[r] = 0;
    }
}

static void FM_S(store_t)(T *restrict dst, const T *restrict src, int64_t w, int64_t r0, int64_t nb) {
    for (int64_t r = 0; r < nb; ++r)
        for (int64_t k = 0; k < w; ++k) dst[(r0 + r) * w + k] = src[k * BR + r];
}

typedef struct {
    int64_t C, W, O, nh, Wr, nr, U, rgb, normals;
    double beta, inv_scale;
    /* parameter offsets */
    int64_t oM, ob, oP, oH, oMf, oMu, oc, oPr, oHr, Q, Qr, w0r;
    /* scratch, each [rows][BR] */
    T *fT, *xT, *JT, *dT, *z, *h, *s, *d, *dt, *gT, *nT, *u, *a, *hr, *rgbT;
    T *da, *gnT, *ggT, *D, *sec, *dq, *gfT, *du, *tmp, *e;
    T *mem;
} FM_S(Ctx);

static int FM_S(ctx_init)(FM_S(Ctx) *c, const int64_t *dims, double beta, double inv_scale) {
    c->C = dims[0], c->W = dims[1], c->O = dims[2], c->nh = dims[3], c->Wr = dims[4], c->nr = dims[5];
    c->U = dims[6], c->rgb = dims[7], c->normals = dims[8];
    c->beta = beta, c->inv_scale = inv_scale;
    const int64_t C = c->C, W = c->W, O = c->O, nh = c->nh, Wr = c->Wr, nr = c->nr, U = c->U;
    c->Q = nh * W + O;
    c->Qr = nr * Wr + 3;
    c->w0r = nr ? Wr : 3;
    c->oM = 0, c->ob = c->Q * C, c->oP = c->ob + c->Q, c->oH = c->oP + W * 3;
    c->oMf = c->oH + (nh - 1) * W * W + O * W;
    c->oMu = c->oMf + c->Qr * C, c->oc = c->oMu + c->Qr * U, c->oPr = c->oc + c->Qr, c->oHr = c->oPr + c->w0r * 3;
    int64_t wmax = C > W ? C : W;
    wmax = wmax > Wr ? wmax : Wr;
    wmax = wmax > 3 ? wmax : 3;
    const int64_t sizes[] = {C, 3, 3 * C, 3, c->Q, nh * W, nh * W, nh * W, nh * W, C, 3, U, c->Qr, nr * Wr, 3,
                             c->Qr, 3, C, nh * W, nh * W, c->Q, C, U, wmax, W};
    const int n_arr = (int)(sizeof(sizes) / sizeof(sizes[0]));
    int64_t total = 0;
    for (int i = 0; i < n_arr; ++i) total += sizes[i] * BR;
    void *mem = NULL;
    if (posix_memalign(&mem, 64, (size_t)(total * (int64_t)sizeof(T)))) return 1;
    c->mem = (T *)mem;
    T **arrs[] = {&c->fT, &c->xT, &c->JT, &c->dT, &c->z, &c->h, &c->s, &c->d, &c->dt, &c->gT, &c->nT, &c->u,
                  &c->a, &c->hr, &c->rgbT, &c->da, &c->gnT, &c->ggT, &c->D, &c->sec, &c->dq, &c->gfT, &c->du,
                  &c->tmp, &c->e};
    T *p = c->mem;
    for (int i = 0; i < n_arr; ++i) {
        *arrs[i] = p;
        p += sizes[i] * BR;
    }
    return 0;
}

/* Forward of one block (rows r0 .. r0 + nb): fills z, h, s (and d, dt, gT, nT) (and u, a, hr, rgbT). */
static void FM_S(block_forward)(FM_S(Ctx) *c, const T *prm, const T *f, const T *x, const T *J, const T *dirs,
                                int64_t r0, int64_t nb) {
    const int64_t C = c->C, W = c->W, O = c->O, nh = c->nh, Wr = c->Wr, nr = c->nr, U = c->U, Q = c->Q;
    const T beta = (T)c->beta, inv_beta = (T)(1.0 / c->beta), inv_scale = (T)c->inv_scale;
    FM_S(load_t)(c->fT, f, C, r0, nb);
    FM_S(load_t)(c->xT, x, 3, r0, nb);
    /* SDF MLP */
    for (int64_t j = 0; j < Q; ++j)
        for (int r = 0; r < BR; ++r) c->z[j * BR + r] = prm[c->ob + j];
    FM_S(mm_acc)(c->z, prm + c->oM, C, c->fT, Q, C);
    FM_S(mm_acc)(c->z, prm + c->oP, 3, c->xT, W, 3);
    for (int64_t l = 0; l < nh; ++l) {
        const T *zl = c->z + l * W * BR;
        T *hl = c->h + l * W * BR, *sl = c->s + l * W * BR;
        for (int64_t i = 0; i < W * BR; ++i) {
            const T zz = zl[i], bz = beta * zz;
            const T t = FM_EXP(-(bz < 0 ? -bz : bz));
            const T inv = 1 / (1 + t);
            T sp = (zz > 0 ? zz : 0) + FM_LOG1P(t) * inv_beta;
            T sg = bz >= 0 ? inv : t * inv;
            const int lin = bz > (T)20;  /* nn.Softplus threshold: exactly linear there */
            hl[i] = lin ? zz : sp;
            sl[i] = lin ? (T)1 : sg;
        }
        const int64_t wout = l < nh - 1 ? W : O;
        FM_S(mm_acc)(c->z + (l + 1) * W * BR, prm + c->oH + l * W * W, W, hl, wout, W);
    }
    if (!c->normals) return;
    /* analytic normal: d_{nh-1} = s * H_last[0]; d_{l-1} = s_{l-1} * (H_{l-1}^T d_l); dt = the bracket */
    const T *hlast0 = prm + c->oH + (nh - 1) * W * W;
    for (int64_t j = 0; j < W; ++j)
        for (int r = 0; r < BR; ++r) {
            const int64_t i = ((nh - 1) * W + j) * BR + r;
            c->dt[i] = hlast0[j];
            c->d[i] = c->s[i] * hlast0[j];
        }
    for (int64_t l = nh - 1; l > 0; --l) {
        T *dtl = c->dt + (l - 1) * W * BR;
        memset(dtl, 0, sizeof(T) * W * BR);
        FM_S(mtm_acc)(dtl, prm + c->oH + (l - 1) * W * W, W, c->d + l * W * BR, W, W);
        for (int64_t i = 0; i < W * BR; ++i) c->d[(l - 1) * W * BR + i] = c->s[(l - 1) * W * BR + i] * dtl[i];
    }
    const T *mlast0 = prm + c->oM + nh * W * C;
    for (int64_t k = 0; k < C; ++k)
        for (int r = 0; r < BR; ++r) c->gT[k * BR + r] = mlast0[k];
    FM_S(mtm_acc)(c->gT, prm + c->oM, C, c->d, nh * W, C);
    memset(c->nT, 0, sizeof(T) * 3 * BR);
    FM_S(mtm_acc)(c->nT, prm + c->oP, 3, c->d, W, 3);
    FM_S(load_t)(c->JT, J, 3 * C, r0, nb);
    for (int64_t q = 0; q < 3; ++q) {
        T acc[BR];
        for (int r = 0; r < BR; ++r) acc[r] = 0;
        for (int64_t k = 0; k < C; ++k)
            for (int r = 0; r < BR; ++r) acc[r] += c->JT[(q * C + k) * BR + r] * c->gT[k * BR + r];
        for (int r = 0; r < BR; ++r) c->nT[q * BR + r] += acc[r] * inv_scale;
    }
    if (!c->rgb) return;
    /* RGB MLP on u = [dir, normal, geo] */
    const int64_t Qr = c->Qr;
    FM_S(load_t)(c->u, dirs, 3, r0, nb);
    memcpy(c->u + 3 * BR, c->nT, sizeof(T) * 3 * BR);
    memcpy(c->u + 6 * BR, c->z + (nh * W + 1) * BR, sizeof(T) * (U - 6) * BR);
    for (int64_t j = 0; j < Qr; ++j)
        for (int r = 0; r < BR; ++r) c->a[j * BR + r] = prm[c->oc + j];
    FM_S(mm_acc)(c->a, prm + c->oMf, C, c->fT, Qr, C);
    FM_S(mm_acc)(c->a, prm + c->oMu, U, c->u, Qr, U);
    FM_S(mm_acc)(c->a, prm + c->oPr, 3, c->xT, c->w0r, 3);
    for (int64_t l = 0; l < nr; ++l) {
        const T *al = c->a + l * Wr * BR;
        T *hl = c->hr + l * Wr * BR;
        for (int64_t i = 0; i < Wr * BR; ++i) hl[i] = al[i] > 0 ? al[i] : 0;
        const int64_t wout = l < nr - 1 ? Wr : 3;
        FM_S(mm_acc)(c->a + (l + 1) * Wr * BR, prm + c->oHr + l * Wr * Wr, Wr, hl, wout, Wr);
    }
    const T *al = c->a + nr * Wr * BR;
    for (int64_t i = 0; i < 3 * BR; ++i) {
        const T v = al[i];
        const T t = FM_EXP(v < 0 ? v : -v);
        const T inv = 1 / (1 + t);
        c->rgbT[i] = v >= 0 ? inv : t * inv;
    }
}

/* Forward for rows [r0, r1): out [N, O]; normal [N, 3] (normals); rgb [N, 3] (rgb). Returns 0 on success. */
int FM_S(field_mlp_forward)(const int64_t *dims, double beta, double inv_scale, const T *prm, const T *f,
                            const T *x, const T *J, const T *dirs, T *out, T *normal, T *rgb, int64_t r0,
                            int64_t r1) {
    FM_S(Ctx) c;
    if (FM_S(ctx_init)(&c, dims, beta, inv_scale)) return 1;
    for (int64_t b0 = r0; b0 < r1; b0 += BR) {
        const int64_t nb = r1 - b0 < BR ? r1 - b0 : BR;
        FM_S(block_forward)(&c, prm, f, x, J, dirs, b0, nb);
        FM_S(store_t)(out, c.z + c.nh * c.W * BR, c.O, b0, nb);
        if (c.normals) FM_S(store_t)(normal, c.nT, 3, b0, nb);
        if (c.rgb) FM_S(store_t)(rgb, c.rgbT, 3, b0, nb);
    }
    free(c.mem);
    return 0;
}

/* Backward for rows [r0, r1). Upstream gradients g_sdf [N], g_n [N, 3], g_rgb [N, 3] may be NULL.
 * Writes grad_f [N, C]; where dw [N, 3, 8] is given (the volume gradient of the normal is wanted) also
 * g_out [N, C] = d sdf / d f and u_out [N, 8] = sum_a dw[:, a] gn_a / scale (the splat's source of g).
 * Parameter gradients are added to dprm. Returns 0 on success. */
int FM_S(field_mlp_backward)(const int64_t *dims, double beta, double inv_scale, const T *prm, const T *f,
                             const T *x, const T *J, const T *dirs, const T *g_sdf, const T *g_n, const T *g_rgb,
                             const T *dw, T *grad_f, T *g_out, T *u_out, T *dprm, int64_t r0, int64_t r1) {
    FM_S(Ctx) c;
    if (FM_S(ctx_init)(&c, dims, beta, inv_scale)) return 1;
    const int64_t C = c.C, W = c.W, O = c.O, nh = c.nh, Wr = c.Wr, nr = c.nr, U = c.U, Q = c.Q, Qr = c.Qr;
    const T betaT = (T)beta, inv_scaleT = (T)inv_scale;
    const int64_t P = dims[9];
    V *dl = NULL; /* lane-wise parameter gradients, summed into dprm at the end */
    if (posix_memalign((void **)&dl, 64, (size_t)P * sizeof(V))) {
        free(c.mem);
        return 1;
    }
    memset(dl, 0, (size_t)P * sizeof(V));
    const int rgb_grad = c.rgb && g_rgb;
    const int normal_grad = c.normals && (g_n || rgb_grad);
    for (int64_t b0 = r0; b0 < r1; b0 += BR) {
        const int64_t nb = r1 - b0 < BR ? r1 - b0 : BR;
        FM_S(block_forward)(&c, prm, f, x, J, dirs, b0, nb);
        memset(c.gfT, 0, sizeof(T) * C * BR);
        memset(c.gnT, 0, sizeof(T) * 3 * BR);
        memset(c.dq + nh * W * BR, 0, sizeof(T) * O * BR);
        /* ---- RGB backward */
        if (rgb_grad) {
            T *dal = c.da + nr * Wr * BR;
            FM_S(load_t)(dal, g_rgb, 3, b0, nb);
            for (int64_t i = 0; i < 3 * BR; ++i) dal[i] *= c.rgbT[i] * (1 - c.rgbT[i]);
            for (int64_t l = nr; l > 0; --l) {
                const int64_t wl = l < nr ? Wr : 3;
                const T *hl = c.hr + (l - 1) * Wr * BR;
                const T *Hl = prm + c.oHr + (l - 1) * Wr * Wr;
                FM_S(outer_acc)(dl + c.oHr + (l - 1) * Wr * Wr, Wr, c.da + l * Wr * BR, hl, wl, Wr);
                T *dp = c.da + (l - 1) * Wr * BR;
                memset(c.tmp, 0, sizeof(T) * Wr * BR);
                FM_S(mtm_acc)(c.tmp, Hl, Wr, c.da + l * Wr * BR, wl, Wr);
                for (int64_t i = 0; i < Wr * BR; ++i) dp[i] = hl[i] > 0 ? c.tmp[i] : 0;
            }
            FM_S(outer_acc)(dl + c.oPr, 3, c.da, c.xT, c.w0r, 3);
            FM_S(rowsum_acc)(dl + c.oc, c.da, Qr);
            FM_S(outer_acc)(dl + c.oMf, C, c.da, c.fT, Qr, C);
            FM_S(outer_acc)(dl + c.oMu, U, c.da, c.u, Qr, U);
            FM_S(mtm_acc)(c.gfT, prm + c.oMf, C, c.da, Qr, C);
            memset(c.du, 0, sizeof(T) * U * BR);
            FM_S(mtm_acc)(c.du, prm + c.oMu, U, c.da, Qr, U);
            memcpy(c.gnT, c.du + 3 * BR, sizeof(T) * 3 * BR);
            memcpy(c.dq + (nh * W + 1) * BR, c.du + 6 * BR, sizeof(T) * (U - 6) * BR);
        }
        if (c.normals && g_n) {
            FM_S(load_t)(c.tmp, g_n, 3, b0, nb);
            for (int64_t i = 0; i < 3 * BR; ++i) c.gnT[i] += c.tmp[i];
        }
        /* ---- normal backward: n = J g / scale + P^T d_0 */
        if (normal_grad) {
            for (int64_t k = 0; k < C; ++k)
                for (int r = 0; r < BR; ++r)
                    c.ggT[k * BR + r] = (c.JT[k * BR + r] * c.gnT[r] + c.JT[(C + k) * BR + r] * c.gnT[BR + r] +
                                         c.JT[(2 * C + k) * BR + r] * c.gnT[2 * BR + r]) * inv_scaleT;
            if (dw) {
                FM_S(store_t)(g_out, c.gT, C, b0, nb);
                for (int64_t r = 0; r < nb; ++r) {
                    const T *w = dw + (b0 + r) * 24;
                    const T g0 = c.gnT[r], g1 = c.gnT[BR + r], g2 = c.gnT[2 * BR + r];
                    for (int k = 0; k < 8; ++k)
                        u_out[(b0 + r) * 8 + k] = (w[k] * g0 + w[8 + k] * g1 + w[16 + k] * g2) * inv_scaleT;
                }
            }
            memset(c.D, 0, sizeof(T) * nh * W * BR);
            FM_S(mm_acc)(c.D, prm + c.oM, C, c.ggT, nh * W, C);
            FM_S(outer_acc)(dl + c.oM, C, c.d, c.ggT, nh * W, C);
            FM_S(rowsum_acc)(dl + c.oM + nh * W * C, c.ggT, C);
            FM_S(mm_acc)(c.D, prm + c.oP, 3, c.gnT, W, 3);
            FM_S(outer_acc)(dl + c.oP, 3, c.d, c.gnT, W, 3);
            for (int64_t l = 1; l <= nh; ++l) {
                const T *Dp = c.D + (l - 1) * W * BR, *sl = c.s + (l - 1) * W * BR, *dtl = c.dt + (l - 1) * W * BR;
                T *secl = c.sec + (l - 1) * W * BR;
                for (int64_t i = 0; i < W * BR; ++i) {
                    c.e[i] = sl[i] * Dp[i];
                    secl[i] = dtl[i] * Dp[i] * (sl[i] - sl[i] * sl[i]) * betaT;
                }
                if (l < nh) {
                    FM_S(mm_acc)(c.D + l * W * BR, prm + c.oH + (l - 1) * W * W, W, c.e, W, W);
                    FM_S(outer_acc)(dl + c.oH + (l - 1) * W * W, W, c.d + l * W * BR, c.e, W, W);
                } else {
                    FM_S(rowsum_acc)(dl + c.oH + (nh - 1) * W * W, c.e, W);
                }
            }
        }
        /* ---- SDF backward */
        if (g_sdf) {
            T *row = c.dq + nh * W * BR;
            for (int64_t r = 0; r < nb; ++r) row[r] = g_sdf[b0 + r];
        }
        for (int64_t l = nh; l > 0; --l) {
            const int64_t wl = l < nh ? W : O;
            const T *hl = c.h + (l - 1) * W * BR, *sl = c.s + (l - 1) * W * BR;
            const T *Hl = prm + c.oH + (l - 1) * W * W;
            FM_S(outer_acc)(dl + c.oH + (l - 1) * W * W, W, c.dq + l * W * BR, hl, wl, W);
            memset(c.tmp, 0, sizeof(T) * W * BR);
            FM_S(mtm_acc)(c.tmp, Hl, W, c.dq + l * W * BR, wl, W);
            T *dp = c.dq + (l - 1) * W * BR;
            if (normal_grad) {
                const T *secl = c.sec + (l - 1) * W * BR;
                for (int64_t i = 0; i < W * BR; ++i) dp[i] = c.tmp[i] * sl[i] + secl[i];
            } else {
                for (int64_t i = 0; i < W * BR; ++i) dp[i] = c.tmp[i] * sl[i];
            }
        }
        FM_S(outer_acc)(dl + c.oP, 3, c.dq, c.xT, W, 3);
        FM_S(outer_acc)(dl + c.oM, C, c.dq, c.fT, Q, C);
        FM_S(rowsum_acc)(dl + c.ob, c.dq, Q);
        FM_S(mtm_acc)(c.gfT, prm + c.oM, C, c.dq, Q, C);
        FM_S(store_t)(grad_f, c.gfT, C, b0, nb);
    }
    for (int64_t j = 0; j < P; ++j) {
        T lanes[VL], acc = 0;
        memcpy(lanes, &dl[j], sizeof(V));
        for (int64_t v = 0; v < VL; ++v) acc += lanes[v];
        dprm[j] += acc;
    }
    free(dl);
    free(c.mem);
    return 0;
}

#undef V
#undef VL
#undef NV
#undef T
#endif
