/* A small executor for exported inference graphs at a fixed batch size (float32).
 *
 * pipeline/models/graphexec.py lowers an ONNX graph (feasibility.onnx, inverse.onnx) to a
 * program of a few primitive operations over one float32 arena; this file runs it. The
 * lowering resolves every shape, folds every constant and turns the data movement (Slice,
 * Gather, Transpose, Concat, broadcasting) into index tables, so one call is one loop over
 * ~100-250 records, without the per-node dispatch that dominates ONNX Runtime at a handful
 * of rows.
 *
 * Spaces: the arena (float32, per call: the small constants copied in, then the inputs and
 * every intermediate value), the weights (float32, read-only: the matrix operands of
 * MATMUL) and the pool (int32 index tables). A ref (mode, base, table) addresses element i
 * of an operand at arena[base + i] (mode 0), arena[base] (mode 1) or arena[pool[table + i]]
 * (mode 2); mode -1 is no operand. Booleans are 0.0 / 1.0.
 *
 * Records: REC int32 each, [op, fn, n, g, out(3), a(3), b(3), c(3), extra(8)]; the float
 * parameters (clip bounds, epsilon) are stored as their bit patterns in extra[4], extra[5];
 * MATMUL's extra is [K, N, batch table, B's space (1: weights), B's row stride].
 * prepare() checks every address of every record against the spaces' sizes once, so a
 * wrong program raises ValueError instead of reading out of bounds.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <pthread.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define REC 24
enum { OP_MAP = 1, OP_UNARY, OP_BINARY, OP_WHERE, OP_MATMUL, OP_REDUCE, OP_LAYERNORM, OP_LAST };
enum { U_COPY, U_SQRT, U_SIGMOID, U_TANH, U_EXP, U_ATAN, U_FLOOR, U_CLIP, U_NEG, U_ABS,
       U_RELU, U_BOOL, U_NOT, U_LOG, U_SOFTPLUS, U_LAST };
enum { B_ADD, B_SUB, B_MUL, B_DIV, B_GT, B_GE, B_LT, B_LE, B_EQ, B_MAX, B_MIN, B_POW, B_AND,
       B_OR, B_LAST };
enum { R_SUM, R_MEAN, R_L2, R_MAX, R_MIN, R_LOGSUMEXP, R_LAST };
#define MAXIO 8

/* The loops below are compiled for AVX-512, AVX2 + FMA and baseline x86-64; the loader picks
 * the CPU's best. */
#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define CLONES
#endif

typedef struct {
    Py_ssize_t nrec, ninit, arena, nweights, npool;
    int32_t *prog, *pool;
    float *init;
    const float *weights; /* the caller's buffer, held (programs of one graph share it) */
    Py_buffer wbuf;
    int has_wbuf;
    int nin, nout;
    Py_ssize_t in_base[MAXIO], in_size[MAXIO], out_base[MAXIO], out_size[MAXIO];
    int out_bool[MAXIO];
} program;

static inline float ld(const float *ar, const int32_t *pool, const int32_t *ref, Py_ssize_t i) {
    switch (ref[0]) {
        case 0: return ar[ref[1] + i];
        case 1: return ar[ref[1]];
        default: return ar[pool[ref[2] + i]];
    }
}

static inline float fparam(const int32_t *r, int k) {
    float f;
    memcpy(&f, r + 16 + k, sizeof f);
    return f;
}

/* floor(x) in float32 without a libm call, so loops of it vectorise (|x| >= 2^23 is an
 * integer already; NaN passes through). */
static inline __attribute__((always_inline)) float floor_f(float x) {
    float t = (float)(int32_t)(fabsf(x) < 8388608.0f ? x : 0.0f);
    t = t > x ? t - 1.0f : t;
    return fabsf(x) < 8388608.0f ? t : x;
}

/* e^x in float32, branch-free so loops of it vectorise: x = n ln 2 + r, |r| <= ln 2 / 2
 * (n rounded to nearest by adding and subtracting 1.5 * 2^23), e^r by its degree-6 Taylor
 * polynomial (relative error < 3e-7, 2.5 ulp; tests/graphexec/test_executor.py); the input is clamped
 * to [-87.3, 88.7], where e^x is a normal float. */
static inline __attribute__((always_inline)) float fast_exp(float x) {
    x = x < -87.3f ? -87.3f : x;
    x = x > 88.7f ? 88.7f : x;
    const float n = (x * 1.44269504f + 12582912.0f) - 12582912.0f;
    const float r = (x - n * 0.693359375f) + n * 2.12194440e-4f;
    float p = 1.0f / 720.0f;
    p = p * r + 1.0f / 120.0f;
    p = p * r + 1.0f / 24.0f;
    p = p * r + 1.0f / 6.0f;
    p = p * r + 0.5f;
    p = p * r + 1.0f;
    p = p * r + 1.0f;
    const int32_t bits = ((int32_t)n + 127) << 23;
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

/* An operand's elements i0 .. i0+len as a pointer with stride 1 (contiguous, or gathered
 * through its table into tmp) or 0 (a broadcast scalar). */
static inline __attribute__((always_inline)) const float *operand(const float *ar, const int32_t *pool, const int32_t *ref,
                                   Py_ssize_t i0, Py_ssize_t len, float *tmp, int *stride) {
    switch (ref[0]) {
        case 0: *stride = 1; return ar + ref[1] + i0;
        case 1: *stride = 0; return ar + ref[1];
        default:
            for (Py_ssize_t j = 0; j < len; j++) tmp[j] = ar[pool[ref[2] + i0 + j]];
            *stride = 1;
            return tmp;
    }
}

#define CH 512
/* an output never overlaps its operands (the lowering allocates it fresh) */
#define IVDEP _Pragma("GCC ivdep")
#define UN(EXPR)                                                       \
    do {                                                               \
        if (sa)                                                        \
            IVDEP for (Py_ssize_t j = 0; j < len; j++) {               \
                const float x = pa[j];                                 \
                d[j] = (EXPR);                                         \
            }                                                          \
        else {                                                         \
            const float x = pa[0];                                     \
            for (Py_ssize_t j = 0; j < len; j++) d[j] = (EXPR);        \
        }                                                              \
    } while (0)

CLONES static void unary_op(int fn, Py_ssize_t n, const float *ar, const int32_t *pool,
                     const int32_t *ref, float lo, float hi, float *restrict dst) {
    float tmp[CH];
    for (Py_ssize_t i0 = 0; i0 < n; i0 += CH) {
        const Py_ssize_t len = n - i0 < CH ? n - i0 : CH;
        int sa;
        const float *restrict pa = operand(ar, pool, ref, i0, len, tmp, &sa);
        float *restrict d = dst + i0;
        switch (fn) {
            case U_SQRT: UN(sqrtf(x)); break;
            case U_SIGMOID: UN(1.0f / (1.0f + fast_exp(-x))); break;
            case U_TANH: UN(1.0f - 2.0f / (fast_exp(2.0f * x) + 1.0f)); break;
            case U_EXP: UN(fast_exp(x)); break;
            case U_ATAN: UN(atanf(x)); break;
            case U_FLOOR: UN(floor_f(x)); break;
            case U_CLIP: UN(x < lo ? lo : (x > hi ? hi : x)); break;
            case U_NEG: UN(-x); break;
            case U_ABS: UN(fabsf(x)); break;
            case U_RELU: UN(x > 0.0f ? x : 0.0f); break;
            case U_BOOL: UN(x != 0.0f ? 1.0f : 0.0f); break;
            case U_NOT: UN(x != 0.0f ? 0.0f : 1.0f); break;
            case U_LOG: UN(logf(x)); break;
            case U_SOFTPLUS: UN((x > 0.0f ? x : 0.0f) + log1pf(fast_exp(-fabsf(x)))); break;
            default: UN(x);
        }
    }
}

#define BIN(EXPR)                                                      \
    do {                                                               \
        if (sa && sb)                                                  \
            IVDEP for (Py_ssize_t j = 0; j < len; j++) {               \
                const float x = pa[j], y = pb[j];                      \
                d[j] = (EXPR);                                         \
            }                                                          \
        else if (sa) {                                                 \
            const float y = pb[0];                                     \
            IVDEP for (Py_ssize_t j = 0; j < len; j++) {               \
                const float x = pa[j];                                 \
                d[j] = (EXPR);                                         \
            }                                                          \
        } else if (sb) {                                               \
            const float x = pa[0];                                     \
            IVDEP for (Py_ssize_t j = 0; j < len; j++) {               \
                const float y = pb[j];                                 \
                d[j] = (EXPR);                                         \
            }                                                          \
        } else {                                                       \
            const float x = pa[0], y = pb[0];                          \
            for (Py_ssize_t j = 0; j < len; j++) d[j] = (EXPR);        \
        }                                                              \
    } while (0)

CLONES static void binary_op(int fn, Py_ssize_t n, const float *ar, const int32_t *pool,
                      const int32_t *ra, const int32_t *rb, float *restrict dst) {
    float ta[CH], tb[CH];
    for (Py_ssize_t i0 = 0; i0 < n; i0 += CH) {
        const Py_ssize_t len = n - i0 < CH ? n - i0 : CH;
        int sa, sb;
        const float *restrict pa = operand(ar, pool, ra, i0, len, ta, &sa);
        const float *restrict pb = operand(ar, pool, rb, i0, len, tb, &sb);
        float *restrict d = dst + i0;
        switch (fn) {
            case B_ADD: BIN(x + y); break;
            case B_SUB: BIN(x - y); break;
            case B_MUL: BIN(x * y); break;
            case B_DIV: BIN(x / y); break;
            case B_GT: BIN(x > y ? 1.0f : 0.0f); break;
            case B_GE: BIN(x >= y ? 1.0f : 0.0f); break;
            case B_LT: BIN(x < y ? 1.0f : 0.0f); break;
            case B_LE: BIN(x <= y ? 1.0f : 0.0f); break;
            case B_EQ: BIN(x == y ? 1.0f : 0.0f); break;
            case B_MAX: BIN(x > y ? x : y); break;
            case B_MIN: BIN(x < y ? x : y); break;
            case B_POW: BIN(powf(x, y)); break;
            case B_AND: BIN((x != 0.0f) && (y != 0.0f) ? 1.0f : 0.0f); break;
            default: BIN((x != 0.0f) || (y != 0.0f) ? 1.0f : 0.0f);
        }
    }
}

/* C (M,N) = A (M,K) @ B (K,N) (+ bias (N)), all row-major. Blocks of R rows by 16 columns
 * accumulate in registers (GCC vector extensions, 8 floats wide) over the whole of K
 * (R = 4, then 1 for the last rows); the last N % 16 columns accumulate row by row. The
 * kernel is cloned per instruction set (CLONES). */
#define NB 16
typedef float v8 __attribute__((vector_size(32)));

static inline __attribute__((always_inline)) v8 load8(const float *p) {
    v8 v;
    memcpy(&v, p, sizeof v);
    return v;
}

#define BLOCK(R)                                                                              \
    static inline __attribute__((always_inline)) void block##R(                              \
        Py_ssize_t K, Py_ssize_t ldb, Py_ssize_t ldc, int nstore, const float *restrict A,    \
        const float *restrict B, const float *restrict bias, float *restrict C) {             \
        v8 lo[R], hi[R];                                                                      \
        const v8 b0 = bias ? load8(bias) : (v8){0}, b1 = bias ? load8(bias + 8) : (v8){0};    \
        for (int r = 0; r < R; r++) lo[r] = b0, hi[r] = b1;                                   \
        for (Py_ssize_t k = 0; k < K; k++) {                                                  \
            const v8 x0 = load8(B + k * ldb), x1 = load8(B + k * ldb + 8);                    \
            for (int r = 0; r < R; r++) {                                                     \
                const float av = A[r * K + k];                                                \
                lo[r] += av * x0, hi[r] += av * x1;                                           \
            }                                                                                 \
        }                                                                                     \
        for (int r = 0; r < R; r++) {                                                        \
            if (nstore == NB) {                                                               \
                memcpy(C + r * ldc, &lo[r], sizeof lo[r]);                                    \
                memcpy(C + r * ldc + 8, &hi[r], sizeof hi[r]);                                \
            } else {                                                                          \
                float t[NB];                                                                  \
                memcpy(t, &lo[r], sizeof lo[r]);                                              \
                memcpy(t + 8, &hi[r], sizeof hi[r]);                                          \
                memcpy(C + r * ldc, t, sizeof(float) * nstore);                               \
            }                                                                                 \
        }                                                                                     \
    }
BLOCK(4)
BLOCK(1)

/* B's rows are ldb >= N floats apart. Weights are stored with their columns (and their
 * bias) padded with zeros to a multiple of NB (ldb), so the last columns run as one more
 * block, of which only N % NB are stored; an unpadded B (ldb < N rounded up) takes the
 * last columns row by row. */
CLONES static void matmul(Py_ssize_t M, Py_ssize_t K, Py_ssize_t N, Py_ssize_t ldb,
                          const float *restrict A, const float *restrict B,
                          const float *restrict bias, float *restrict C) {
    const Py_ssize_t nfull = N - N % NB, nt = N - nfull;
    const int padded = nt && ldb >= nfull + NB;
    const Py_ssize_t nblocks = nfull + (padded ? NB : 0);
    for (Py_ssize_t j0 = 0; j0 < nblocks; j0 += NB) {
        const float *bj = bias ? bias + j0 : NULL;
        const int ns = N - j0 < NB ? (int)(N - j0) : NB;
        Py_ssize_t i = 0;
        for (; i + 4 <= M; i += 4) block4(K, ldb, N, ns, A + i * K, B + j0, bj, C + i * N + j0);
        for (; i < M; i++) block1(K, ldb, N, ns, A + i * K, B + j0, bj, C + i * N + j0);
    }
    if (!nt || padded) return;
    for (Py_ssize_t i = 0; i < M; i++) {
        float acc[NB];
        for (Py_ssize_t j = 0; j < nt; j++) acc[j] = bias ? bias[nfull + j] : 0.0f;
        for (Py_ssize_t k = 0; k < K; k++) {
            const float av = A[i * K + k], *b = B + k * ldb + nfull;
            for (Py_ssize_t j = 0; j < nt; j++) acc[j] += av * b[j];
        }
        memcpy(C + i * N + nfull, acc, sizeof(float) * nt);
    }
}

/* Sum of x[0..w), in 8 interleaved partial sums (a vectorisable order). */
static inline __attribute__((always_inline)) float sum8(const float *x, Py_ssize_t w) {
    v8 acc = {0};
    Py_ssize_t j = 0;
    for (; j + 8 <= w; j += 8) acc += load8(x + j);
    float s = 0.0f;
    for (int k = 0; k < 8; k++) s += acc[k];
    for (; j < w; j++) s += x[j];
    return s;
}

static inline __attribute__((always_inline)) float sumsq8(const float *x, Py_ssize_t w, float mean) {
    v8 acc = {0};
    Py_ssize_t j = 0;
    for (; j + 8 <= w; j += 8) {
        const v8 d = load8(x + j) - mean;
        acc += d * d;
    }
    float s = 0.0f;
    for (int k = 0; k < 8; k++) s += acc[k];
    for (; j < w; j++) s += (x[j] - mean) * (x[j] - mean);
    return s;
}

CLONES static void layernorm(Py_ssize_t rows, Py_ssize_t w, const float *x, const float *scale,
                             const float *bias, float eps, float *restrict y) {
    for (Py_ssize_t r = 0; r < rows; r++, x += w, y += w) {
        const float mean = sum8(x, w) / (float)w;
        const float inv = 1.0f / sqrtf(sumsq8(x, w, mean) / (float)w + eps);
        if (bias)
            IVDEP for (Py_ssize_t j = 0; j < w; j++) y[j] = (x[j] - mean) * inv * scale[j] + bias[j];
        else
            IVDEP for (Py_ssize_t j = 0; j < w; j++) y[j] = (x[j] - mean) * inv * scale[j];
    }
}

/* log sum exp of one group, shifted by its maximum (no overflow) */
static float logsumexp(Py_ssize_t g, Py_ssize_t j0, const float *ar, const int32_t *pool,
                       const int32_t *ref) {
    float m = ld(ar, pool, ref, j0), s = 0.0f;
    for (Py_ssize_t k = 1; k < g; k++) {
        const float v = ld(ar, pool, ref, j0 + k);
        m = v > m ? v : m;
    }
    if (isinf(m)) return m;
    for (Py_ssize_t k = 0; k < g; k++) s += expf(ld(ar, pool, ref, j0 + k) - m);
    return m + logf(s);
}

static void reduce(int fn, Py_ssize_t nout, Py_ssize_t g, const float *ar, const int32_t *pool,
                   const int32_t *ref, float *out) {
    for (Py_ssize_t j = 0; j < nout; j++) {
        if (fn == R_LOGSUMEXP) {
            out[j] = logsumexp(g, j * g, ar, pool, ref);
            continue;
        }
        float acc = ld(ar, pool, ref, j * g);
        if (fn == R_L2) acc *= acc;
        for (Py_ssize_t k = 1; k < g; k++) {
            const float v = ld(ar, pool, ref, j * g + k);
            switch (fn) {
                case R_L2: acc += v * v; break;
                case R_MAX: acc = v > acc ? v : acc; break;
                case R_MIN: acc = v < acc ? v : acc; break;
                default: acc += v;
            }
        }
        out[j] = fn == R_L2 ? sqrtf(acc) : (fn == R_MEAN ? acc / (float)g : acc);
    }
}

static void execute(const program *p, float *ar) {
    const int32_t *pool = p->pool;
    for (Py_ssize_t r = 0; r < p->nrec; r++) {
        const int32_t *o = p->prog + REC * r;
        const int fn = o[1];
        const Py_ssize_t n = o[2], g = o[3];
        const int32_t *out = o + 4, *a = o + 7, *b = o + 10, *c = o + 13;
        float *dst = ar + out[1];
        switch (o[0]) {
            case OP_MAP:
                if (out[0] == 0)
                    for (Py_ssize_t i = 0; i < n; i++) dst[i] = ld(ar, pool, a, i);
                else
                    for (Py_ssize_t i = 0; i < n; i++) ar[pool[out[2] + i]] = ld(ar, pool, a, i);
                break;
            case OP_UNARY: unary_op(fn, n, ar, pool, a, fparam(o, 4), fparam(o, 5), dst); break;
            case OP_BINARY: binary_op(fn, n, ar, pool, a, b, dst); break;
            case OP_WHERE:
                for (Py_ssize_t i = 0; i < n; i++)
                    dst[i] = ld(ar, pool, a, i) != 0.0f ? ld(ar, pool, b, i) : ld(ar, pool, c, i);
                break;
            case OP_MATMUL: {
                const Py_ssize_t K = o[16], N = o[17], ldb = o[20];
                const int32_t *t = pool + o[18];
                const float *bs = o[19] ? p->weights : ar;
                for (Py_ssize_t i = 0; i < n; i++, t += 3)
                    matmul(g, K, N, ldb, ar + a[1] + t[0], bs + b[1] + t[1],
                           c[0] < 0 ? NULL : ar + c[1], dst + t[2]);
                break;
            }
            case OP_REDUCE: reduce(fn, n, g, ar, pool, a, dst); break;
            case OP_LAYERNORM:
                layernorm(n, g, ar + a[1], ar + b[1], c[0] < 0 ? NULL : ar + c[1], fparam(o, 4),
                          dst);
                break;
        }
    }
}

/* ---- validation: every address a record can touch lies inside its space ---- */

static int span_ok(Py_ssize_t base, Py_ssize_t count, Py_ssize_t size) {
    return base >= 0 && count >= 0 && base + count <= size;
}

/* A ref reading (or writing) count elements of a space of `size` floats. */
static int ref_ok(const program *p, const int32_t *ref, Py_ssize_t count, Py_ssize_t size) {
    switch (ref[0]) {
        case 0: return span_ok(ref[1], count, size);
        case 1: return count == 0 || span_ok(ref[1], 1, size);
        case 2:
            if (!span_ok(ref[2], count, p->npool)) return 0;
            for (Py_ssize_t i = 0; i < count; i++)
                if (p->pool[ref[2] + i] < 0 || p->pool[ref[2] + i] >= size) return 0;
            return 1;
        default: return 0;
    }
}

static int record_ok(const program *p, const int32_t *o) {
    const Py_ssize_t n = o[2], g = o[3], A = p->arena;
    const int32_t *out = o + 4, *a = o + 7, *b = o + 10, *c = o + 13;
    if (n < 0 || g < 0) return 0;
    switch (o[0]) {
        case OP_MAP: return (out[0] == 0 || out[0] == 2) && ref_ok(p, out, n, A) && ref_ok(p, a, n, A);
        case OP_UNARY:
            return o[1] >= 0 && o[1] < U_LAST && out[0] == 0 && ref_ok(p, out, n, A) &&
                   ref_ok(p, a, n, A);
        case OP_BINARY:
            return o[1] >= 0 && o[1] < B_LAST && out[0] == 0 && ref_ok(p, out, n, A) &&
                   ref_ok(p, a, n, A) && ref_ok(p, b, n, A);
        case OP_WHERE:
            return out[0] == 0 && ref_ok(p, out, n, A) && ref_ok(p, a, n, A) &&
                   ref_ok(p, b, n, A) && ref_ok(p, c, n, A);
        case OP_MATMUL: {
            const Py_ssize_t K = o[16], N = o[17], ldb = o[20], bsize = o[19] ? p->nweights : A;
            /* a padded B (ldb past N's last block) is read, with its bias, to ldb columns */
            const Py_ssize_t width = ldb >= N - N % NB + NB ? ldb : N;
            if (K < 1 || N < 1 || ldb < N || a[0] != 0 || b[0] != 0 || out[0] != 0) return 0;
            if (!span_ok(o[18], 3 * n, p->npool)) return 0;
            if (c[0] >= 0 && !(c[0] == 0 && span_ok(c[1], width, A))) return 0;
            for (Py_ssize_t i = 0; i < n; i++) {
                const int32_t *t = p->pool + o[18] + 3 * i;
                if (!span_ok((Py_ssize_t)a[1] + t[0], g * K, A) ||
                    !span_ok((Py_ssize_t)b[1] + t[1], (K - 1) * ldb + width, bsize) ||
                    !span_ok((Py_ssize_t)out[1] + t[2], g * N, A))
                    return 0;
            }
            return 1;
        }
        case OP_REDUCE:
            return o[1] >= 0 && o[1] < R_LAST && g >= 1 && out[0] == 0 &&
                   ref_ok(p, out, n, A) && ref_ok(p, a, n * g, A);
        case OP_LAYERNORM:
            return g >= 1 && out[0] == 0 && a[0] == 0 && b[0] == 0 && ref_ok(p, out, n * g, A) &&
                   ref_ok(p, a, n * g, A) && ref_ok(p, b, g, A) && (c[0] < 0 || (c[0] == 0 && ref_ok(p, c, g, A)));
        default: return 0;
    }
}

/* ---- Python interface ---- */

static void program_free(PyObject *cap) {
    program *p = PyCapsule_GetPointer(cap, "graphexec.program");
    if (!p) return;
    if (p->has_wbuf) PyBuffer_Release(&p->wbuf);
    free(p->prog), free(p->pool), free(p->init), free(p);
}

static void *copy_buffer(PyObject *obj, Py_ssize_t itemsize, Py_ssize_t *count, const char *name) {
    Py_buffer b;
    if (PyObject_GetBuffer(obj, &b, PyBUF_C_CONTIGUOUS) < 0) return NULL;
    void *out = NULL;
    if (b.len % itemsize)
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes is not a whole number of items", name, b.len);
    else if (!(out = malloc(b.len ? b.len : 1)))
        PyErr_NoMemory();
    else {
        memcpy(out, b.buf, b.len);
        *count = b.len / itemsize;
    }
    PyBuffer_Release(&b);
    return out;
}

/* The weights buffer (read-only, C-contiguous float32), held until the program is freed. */
static int hold_weights(program *p, PyObject *obj) {
    if (PyObject_GetBuffer(obj, &p->wbuf, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return 0;
    p->has_wbuf = 1;
    if (p->wbuf.itemsize != 4 || !p->wbuf.format || strcmp(p->wbuf.format, "f") != 0) {
        PyErr_SetString(PyExc_ValueError, "weights: expected a float32 buffer");
        return 0;
    }
    p->weights = p->wbuf.buf;
    p->nweights = p->wbuf.len / 4;
    return 1;
}

/* prepare(prog int32, init float32, arena, weights float32, pool int32,
 *         inputs ((base, size), ...), outputs ((base, size, is_bool), ...)) -> program */
static PyObject *py_prepare(PyObject *self, PyObject *args) {
    PyObject *oprog, *oinit, *ow, *opool, *oin, *oout;
    Py_ssize_t arena;
    if (!PyArg_ParseTuple(args, "OOnOOO!O!", &oprog, &oinit, &arena, &ow, &opool, &PyTuple_Type,
                          &oin, &PyTuple_Type, &oout))
        return NULL;
    program *p = calloc(1, sizeof *p);
    if (!p) return PyErr_NoMemory();
    PyObject *cap = PyCapsule_New(p, "graphexec.program", program_free);
    if (!cap) {
        free(p);
        return NULL;
    }
    Py_ssize_t nprog = 0;
    p->arena = arena;
    if (!(p->prog = copy_buffer(oprog, 4, &nprog, "prog")) ||
        !(p->init = copy_buffer(oinit, 4, &p->ninit, "init")) ||
        !hold_weights(p, ow) ||
        !(p->pool = copy_buffer(opool, 4, &p->npool, "pool")))
        goto fail;
    p->nrec = nprog / REC;
    p->nin = (int)PyTuple_GET_SIZE(oin), p->nout = (int)PyTuple_GET_SIZE(oout);
    if (nprog % REC || arena < p->ninit || arena > INT32_MAX || p->nin > MAXIO ||
        p->nout > MAXIO) {
        PyErr_SetString(PyExc_ValueError, "bad program sizes");
        goto fail;
    }
    for (int i = 0; i < p->nin; i++)
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(oin, i), "nn", &p->in_base[i], &p->in_size[i]) ||
            !span_ok(p->in_base[i], p->in_size[i], arena)) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "input outside the arena");
            goto fail;
        }
    for (int i = 0; i < p->nout; i++)
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(oout, i), "nnp", &p->out_base[i], &p->out_size[i],
                              &p->out_bool[i]) ||
            !span_ok(p->out_base[i], p->out_size[i], arena)) {
            if (!PyErr_Occurred()) PyErr_SetString(PyExc_ValueError, "output outside the arena");
            goto fail;
        }
    for (Py_ssize_t r = 0; r < p->nrec; r++)
        if (!record_ok(p, p->prog + REC * r)) {
            PyErr_Format(PyExc_ValueError, "record %zd (op %d) addresses outside its spaces", r,
                         p->prog[REC * r]);
            goto fail;
        }
    return cap;
fail:
    Py_DECREF(cap);
    return NULL;
}

/* The calling thread's arena, grown to at least n floats and kept for its next calls (no
 * allocation per call: a malloc and free of the arena put the heap's trimming and page
 * faults in the tail of one query); freed when the thread ends. NULL when out of memory. */
typedef struct {
    float *buf;
    size_t n;
} arena_t;

static pthread_key_t arena_key;
static pthread_once_t arena_once = PTHREAD_ONCE_INIT;

static void arena_free(void *a) {
    if (a) free(((arena_t *)a)->buf), free(a);
}

static void arena_init(void) { pthread_key_create(&arena_key, arena_free); }

static float *thread_arena(Py_ssize_t n) {
    pthread_once(&arena_once, arena_init);
    arena_t *a = pthread_getspecific(arena_key);
    if (!a) {
        if (!(a = calloc(1, sizeof *a))) return NULL;
        pthread_setspecific(arena_key, a);
    }
    const size_t want = n > 0 ? (size_t)n : 1;
    if (a->n < want) {
        float *b = realloc(a->buf, sizeof(float) * want);
        if (!b) return NULL;
        a->buf = b, a->n = want;
    }
    return a->buf;
}

/* run(program, (input float32, ...), (output float32 | bool, ...)) */
static PyObject *py_run(PyObject *self, PyObject *args) {
    PyObject *cap, *oin, *oout;
    if (!PyArg_ParseTuple(args, "OO!O!", &cap, &PyTuple_Type, &oin, &PyTuple_Type, &oout))
        return NULL;
    program *p = PyCapsule_GetPointer(cap, "graphexec.program");
    if (!p) return NULL;
    if (PyTuple_GET_SIZE(oin) != p->nin || PyTuple_GET_SIZE(oout) != p->nout)
        return PyErr_Format(PyExc_ValueError, "expected %d inputs and %d outputs", p->nin, p->nout);
    Py_buffer bufs[2 * MAXIO];
    int nb = 0, ok = 1;
    for (int i = 0; ok && i < p->nin + p->nout; i++) {
        const int is_out = i >= p->nin, k = is_out ? i - p->nin : i;
        PyObject *obj = PyTuple_GET_ITEM(is_out ? oout : oin, k);
        if (PyObject_GetBuffer(obj, &bufs[nb], (is_out ? PyBUF_WRITABLE : 0) | PyBUF_C_CONTIGUOUS) < 0) {
            ok = 0;
            break;
        }
        nb++;
        const Py_ssize_t want = is_out ? p->out_size[k] * (p->out_bool[k] ? 1 : 4) : p->in_size[k] * 4;
        if (bufs[nb - 1].len != want) {
            PyErr_Format(PyExc_ValueError, "%s %d: %zd bytes, expected %zd", is_out ? "output" : "input",
                         k, bufs[nb - 1].len, want);
            ok = 0;
        }
    }
    float *ar = ok ? thread_arena(p->arena) : NULL;
    if (ok && !ar) PyErr_NoMemory();
    if (ar) {
        Py_BEGIN_ALLOW_THREADS
        memcpy(ar, p->init, sizeof(float) * p->ninit);
        for (int i = 0; i < p->nin; i++)
            memcpy(ar + p->in_base[i], bufs[i].buf, sizeof(float) * p->in_size[i]);
        execute(p, ar);
        for (int i = 0; i < p->nout; i++) {
            const float *src = ar + p->out_base[i];
            if (p->out_bool[i]) {
                uint8_t *d = bufs[p->nin + i].buf;
                for (Py_ssize_t j = 0; j < p->out_size[i]; j++) d[j] = src[j] != 0.0f;
            } else
                memcpy(bufs[p->nin + i].buf, src, sizeof(float) * p->out_size[i]);
        }
        Py_END_ALLOW_THREADS
    }
    for (int i = 0; i < nb; i++) PyBuffer_Release(&bufs[i]);
    if (!ar) return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"prepare", py_prepare, METH_VARARGS,
     "prepare(prog, init, arena, weights, pool, inputs, outputs) -> program"},
    {"run", py_run, METH_VARARGS, "run(program, inputs, outputs)"},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, .m_name = "_kernel", .m_size = -1,
                                    .m_methods = methods};

PyMODINIT_FUNC PyInit__kernel(void) { return PyModule_Create(&module); }
