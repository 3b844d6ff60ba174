/* CPU kernels of the fast trilinear lookup (unipad/ops/native.py binds this file; unipad/ops/build_cache.py compiles it).
 *
 * Plain C, no torch headers: tensors arrive as raw pointers to contiguous row-major buffers,
 * corner indices as int64. Each kernel works on a caller-given range so that Python threads
 * (ctypes releases the GIL) can split the work without races:
 *   blend: rows [p0, p1) of the output (every row is written by one thread);
 *   splat: channels [c0, c1) of the table gradient (every table cell is written by one thread);
 *   weights, border_corners: rows [p0, p1) of their outputs.
 * Every function exists for float (suffix _f32) and double (_f64).
 */
#include <math.h>
#include <stdint.h>

/* out[p, g, c] = sum_k w[p, g, k] * table[idx[p, k], c]  for p in [p0, p1).
 * Each corner row is read once per point and blended into all G outputs (they stay in L1); every output
 * element still sums its corners in the order k = 0..7. */
#define DEFINE_BLEND(T, NAME)                                                                  \
    void NAME(T *restrict out, const T *restrict table, const int64_t *restrict idx,          \
              const T *restrict w, int64_t p0, int64_t p1, int64_t G, int64_t C) {            \
        for (int64_t p = p0; p < p1; ++p) {                                                    \
            const int64_t *ip = idx + p * 8;                                                   \
            const T *wp = w + p * G * 8;                                                       \
            T *op = out + p * G * C;                                                           \
            const T *r0 = table + ip[0] * C;                                                   \
            for (int64_t g = 0; g < G; ++g) {                                                  \
                const T w0 = wp[g * 8];                                                        \
                T *o = op + g * C;                                                             \
                for (int64_t c = 0; c < C; ++c) o[c] = w0 * r0[c];                             \
            }                                                                                  \
            for (int k = 1; k < 8; ++k) {                                                      \
                const T *r = table + ip[k] * C;                                                \
                for (int64_t g = 0; g < G; ++g) {                                              \
                    const T wk = wp[g * 8 + k];                                                \
                    T *o = op + g * C;                                                         \
                    for (int64_t c = 0; c < C; ++c) o[c] += wk * r[c];                         \
                }                                                                              \
            }                                                                                  \
        }                                                                                      \
    }

/* grad[idx[p, k], c] += sum_s w_s[p, k] * v_s[p, c]  over all p, for c in [c0, c1).
 * vals[s] is [N, C], wts[s] is [N, 8]; grad is [rows, C] and is only added to. */
#define DEFINE_SPLAT(T, NAME)                                                                  \
    void NAME(T *restrict grad, const int64_t *restrict idx, const T *const *vals,            \
              const T *const *wts, int64_t n_src, int64_t N, int64_t C, int64_t c0,           \
              int64_t c1) {                                                                    \
        T acc[8][256];                                                                         \
        for (int64_t cb = c0; cb < c1; cb += 256) {                                            \
            const int64_t ce = cb + 256 < c1 ? cb + 256 : c1;                                  \
            const int64_t nc = ce - cb;                                                        \
            for (int64_t p = 0; p < N; ++p) {                                                  \
                for (int k = 0; k < 8; ++k) {                                                  \
                    const T wk = wts[0][p * 8 + k];                                            \
                    const T *v = vals[0] + p * C + cb;                                         \
                    for (int64_t c = 0; c < nc; ++c) acc[k][c] = wk * v[c];                    \
                }                                                                              \
                for (int64_t s = 1; s < n_src; ++s) {                                          \
                    const T *v = vals[s] + p * C + cb;                                         \
                    for (int k = 0; k < 8; ++k) {                                              \
                        const T wk = wts[s][p * 8 + k];                                        \
                        for (int64_t c = 0; c < nc; ++c) acc[k][c] += wk * v[c];               \
                    }                                                                          \
                }                                                                              \
                const int64_t *ip = idx + p * 8;                                               \
                for (int k = 0; k < 8; ++k) {                                                  \
                    T *gr = grad + ip[k] * C + cb;                                             \
                    for (int64_t c = 0; c < nc; ++c) gr[c] += acc[k][c];                       \
                }                                                                              \
            }                                                                                  \
        }                                                                                      \
    }

/* out[p, g, 4 dz + 2 dy + dx] = (Z[dz] * Y[dy]) * X[dx] for p in [p0, p1), where the pair of axis a
 * (X, Y, Z = axes 0, 1, 2) is d[p, a, :] when bit a of sel[g] is set and a[p, a, :] otherwise; a and d are
 * [N, 3, 2] (per-axis corner weights and their derivatives). The product order is the torch fallback's. */
#define DEFINE_WEIGHTS(T, NAME)                                                                \
    void NAME(T *restrict out, const T *restrict a, const T *restrict d,                      \
              const int64_t *restrict sel, int64_t G, int64_t p0, int64_t p1) {               \
        for (int64_t p = p0; p < p1; ++p) {                                                    \
            const T *ap = a + p * 6, *dp = d + p * 6;                                          \
            T *o = out + p * G * 8;                                                            \
            for (int64_t g = 0; g < G; ++g, o += 8) {                                          \
                const T *X = (sel[g] & 1) ? dp : ap;                                           \
                const T *Y = ((sel[g] & 2) ? dp : ap) + 2;                                     \
                const T *Z = ((sel[g] & 4) ? dp : ap) + 4;                                     \
                for (int dz = 0; dz < 2; ++dz)                                                 \
                    for (int dy = 0; dy < 2; ++dy) {                                           \
                        const T zy = Z[dz] * Y[dy];                                            \
                        o[4 * dz + 2 * dy] = zy * X[0];                                        \
                        o[4 * dz + 2 * dy + 1] = zy * X[1];                                    \
                    }                                                                          \
            }                                                                                  \
        }                                                                                      \
    }

/* Bilinear corners of torch's grid_sample(mode="bilinear", padding_mode="border", align_corners=False) on
 * [N, h, w] maps, for points p in [p0, p1) of grid [N * M, 2] (normalised x, y; point p is in map p / M):
 * idx [N * M, 8] rows of the [N * h * w] channels-last table, w [N * M, 8] weights in the order nw, ne, sw, se,
 * then four zero-weight pads (the splat's 8 corners). A far corner off the map gets weight 0 and the nw row.
 * The arithmetic (unnormalise as x * w / 2 + (w - 1) / 2, clip, floor, s * e products) is torch's CPU kernel's. */
#define DEFINE_BORDER_CORNERS(T, NAME)                                                         \
    void NAME(int64_t *restrict idx, T *restrict w, const T *restrict grid, int64_t M, int64_t h, \
              int64_t wd, int64_t p0, int64_t p1) {                                            \
        const T sx = (T)wd / 2, ox = (T)(wd - 1) / 2, sy = (T)h / 2, oy = (T)(h - 1) / 2;      \
        for (int64_t p = p0; p < p1; ++p) {                                                    \
            T x = grid[2 * p] * sx + ox, y = grid[2 * p + 1] * sy + oy;                        \
            x = x < 0 ? 0 : (x > (T)(wd - 1) ? (T)(wd - 1) : x);                               \
            y = y < 0 ? 0 : (y > (T)(h - 1) ? (T)(h - 1) : y);                                 \
            const T x0 = floor(x), y0 = floor(y);                                              \
            const T fx = x - x0, fy = y - y0, ex = 1 - fx, ey = 1 - fy;                         \
            const int64_t ix = (int64_t)x0, iy = (int64_t)y0;                                  \
            const int in_x = ix + 1 < wd, in_y = iy + 1 < h;                                   \
            const int64_t base = (p / M) * h * wd + iy * wd + ix;                              \
            int64_t *ip = idx + p * 8;                                                         \
            T *wp = w + p * 8;                                                                 \
            ip[0] = base;                                                                      \
            ip[1] = in_x ? base + 1 : base;                                                    \
            ip[2] = in_y ? base + wd : base;                                                   \
            ip[3] = in_x && in_y ? base + wd + 1 : base;                                       \
            wp[0] = ey * ex;                                                                   \
            wp[1] = in_x ? ey * fx : 0;                                                        \
            wp[2] = in_y ? fy * ex : 0;                                                        \
            wp[3] = in_x && in_y ? fy * fx : 0;                                                \
            for (int k = 4; k < 8; ++k) {                                                      \
                ip[k] = base;                                                                  \
                wp[k] = 0;                                                                     \
            }                                                                                  \
        }                                                                                      \
    }

DEFINE_BLEND(float, blend_f32)
DEFINE_BLEND(double, blend_f64)
DEFINE_SPLAT(float, splat_f32)
DEFINE_SPLAT(double, splat_f64)
DEFINE_WEIGHTS(float, weights_f32)
DEFINE_WEIGHTS(double, weights_f64)
DEFINE_BORDER_CORNERS(float, border_corners_f32)
DEFINE_BORDER_CORNERS(double, border_corners_f64)
