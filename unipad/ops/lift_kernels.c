/* CPU kernels of the camera lift (LSS "voxel pooling"; unipad/ops/lift.py binds this file, unipad/ops/build_cache.py
 * compiles it with -ffp-contract=off, so every product is rounded before it is added, as torch does).
 *
 * Plain C, no torch headers: contiguous row-major buffers, voxel indices as int64 (-1 = outside the grid).
 * Shapes (BN = batch x cameras, D depth bins, HW feature cells per camera, C channels):
 *   prob [BN, D, HW] depth probabilities, ctx [BN, HW, C] context (channels last), idx [BN, D, HW] voxel row,
 *   out / gout [cells, C] the pooled volume (channels last) and its gradient.
 * Work splits without races: lift_fwd over channels [c0, c1) (every volume cell is written by one thread),
 * lift_bwd over cameras [bn0, bn1) (every context row and probability by one thread), voxel_index over points.
 * Every function exists for float (suffix _f32) and double (_f64).
 */
#include <math.h>
#include <stdint.h>

/* out[idx[p], c] += prob[p] * ctx[pixel(p), c] for c in [c0, c1), points p in memory order (b, n, d, cell):
 * the outer product prob x ctx is never stored; the sum order per cell is that of torch's index_add. */
#define DEFINE_FWD(T, NAME)                                                                    \
    void NAME(T *restrict out, const T *restrict prob, const T *restrict ctx,                 \
              const int64_t *restrict idx, int64_t BN, int64_t D, int64_t HW, int64_t C,      \
              int64_t c0, int64_t c1) {                                                        \
        for (int64_t bn = 0; bn < BN; ++bn) {                                                  \
            const T *cb = ctx + bn * HW * C;                                                   \
            for (int64_t d = 0; d < D; ++d) {                                                  \
                const T *pr = prob + (bn * D + d) * HW;                                        \
                const int64_t *ix = idx + (bn * D + d) * HW;                                   \
                for (int64_t q = 0; q < HW; ++q) {                                             \
                    const int64_t v = ix[q];                                                   \
                    if (v < 0) continue;                                                       \
                    const T w = pr[q];                                                         \
                    const T *r = cb + q * C;                                                   \
                    T *o = out + v * C;                                                        \
                    for (int64_t c = c0; c < c1; ++c) o[c] += w * r[c];                        \
                }                                                                              \
            }                                                                                  \
        }                                                                                      \
    }

/* For cameras [bn0, bn1): gprob[p] = <ctx[pixel(p)], gout[idx[p]]> (0 outside the grid) and
 * gctx[cell] = sum_d prob[p] * gout[idx[p]] (over the D points of the cell, d ascending). */
#define DEFINE_BWD(T, NAME)                                                                    \
    void NAME(T *restrict gprob, T *restrict gctx, const T *restrict gout,                    \
              const T *restrict prob, const T *restrict ctx, const int64_t *restrict idx,     \
              int64_t D, int64_t HW, int64_t C, int64_t bn0, int64_t bn1) {                    \
        for (int64_t bn = bn0; bn < bn1; ++bn) {                                               \
            const T *cb = ctx + bn * HW * C;                                                   \
            T *gb = gctx + bn * HW * C;                                                        \
            for (int64_t i = 0; i < HW * C; ++i) gb[i] = 0;                                    \
            for (int64_t d = 0; d < D; ++d) {                                                  \
                const T *pr = prob + (bn * D + d) * HW;                                        \
                const int64_t *ix = idx + (bn * D + d) * HW;                                   \
                T *gp = gprob + (bn * D + d) * HW;                                             \
                for (int64_t q = 0; q < HW; ++q) {                                             \
                    const int64_t v = ix[q];                                                   \
                    if (v < 0) {                                                               \
                        gp[q] = 0;                                                             \
                        continue;                                                              \
                    }                                                                          \
                    const T *g = gout + v * C;                                                 \
                    const T *r = cb + q * C;                                                   \
                    T acc[8] = {0, 0, 0, 0, 0, 0, 0, 0};                                       \
                    int64_t c = 0;                                                             \
                    for (; c + 8 <= C; c += 8)                                                 \
                        for (int k = 0; k < 8; ++k) acc[k] += r[c + k] * g[c + k];             \
                    for (; c < C; ++c) acc[0] += r[c] * g[c];                                  \
                    gp[q] = ((acc[0] + acc[1]) + (acc[2] + acc[3])) +                          \
                            ((acc[4] + acc[5]) + (acc[6] + acc[7]));                           \
                    const T w = pr[q];                                                         \
                    T *gr = gb + q * C;                                                        \
                    for (c = 0; c < C; ++c) gr[c] += w * g[c];                                 \
                }                                                                              \
            }                                                                                  \
        }                                                                                      \
    }

/* lin[r] = ((b Z + iz) Y + iy) X + ix of point rows r in [r0, r1) (r = b P + p; x, y, z at
 * pts + b * sb + p * sp), i = floor((x - lo) / size) per axis as VolumeGrid.voxel_coords computes it in T;
 * -1 where a point is outside the grid (or not finite). */
#define DEFINE_INDEX(T, NAME, FLOOR)                                                           \
    void NAME(int64_t *restrict lin, const T *restrict pts, int64_t P, int64_t sb, int64_t sp, \
              const T *restrict lo, const T *restrict size, int64_t X, int64_t Y, int64_t Z,  \
              int64_t r0, int64_t r1) {                                                        \
        for (int64_t r = r0; r < r1; ++r) {                                                    \
            const int64_t b = r / P, p = r - b * P;                                            \
            const T *x = pts + b * sb + p * sp;                                                \
            const T fx = FLOOR((x[0] - lo[0]) / size[0]);                                      \
            const T fy = FLOOR((x[1] - lo[1]) / size[1]);                                      \
            const T fz = FLOOR((x[2] - lo[2]) / size[2]);                                      \
            const int in = fx >= 0 && fy >= 0 && fz >= 0 && fx < (T)X && fy < (T)Y && fz < (T)Z; \
            lin[r] = in ? ((b * Z + (int64_t)fz) * Y + (int64_t)fy) * X + (int64_t)fx : -1;     \
        }                                                                                      \
    }

DEFINE_FWD(float, lift_fwd_f32)
DEFINE_FWD(double, lift_fwd_f64)
DEFINE_BWD(float, lift_bwd_f32)
DEFINE_BWD(double, lift_bwd_f64)
DEFINE_INDEX(float, voxel_index_f32, floorf)
DEFINE_INDEX(double, voxel_index_f64, floor)
