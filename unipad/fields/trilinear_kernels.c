/* CPU kernels of the fast trilinear lookup (unipad/fields/native.py compiles and loads this file).
 *
 * Plain C, no torch headers: tensors arrive as raw pointers to contiguous row-major buffers,
 * corner indices as int64. Each kernel works on a caller-given range so that Python threads
 * (ctypes releases the GIL) can split the work without races:
 *   blend: rows [p0, p1) of the output (every row is written by one thread);
 *   splat: channels [c0, c1) of the table gradient (every table cell is written by one thread).
 * Every function exists for float (suffix _f32) and double (_f64).
 */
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

DEFINE_BLEND(float, blend_f32)
DEFINE_BLEND(double, blend_f64)
DEFINE_SPLAT(float, splat_f32)
DEFINE_SPLAT(double, splat_f64)
