/* What a grid field's trilinear lookup costs per sample in three table layouts, on this machine:
 *
 *   f32        one vertex a row of 16 floats, one 64-byte line (the native kernel's layout): 8 lines a sample
 *   bf16       one vertex a row of 16 bfloat16s, 32 bytes, two vertices a line: 4 to 8 lines a sample
 *   bf16-pair  line i holds vertices i and i + 1 along x (bfloat16): 4 lines a sample, the f32 table's size
 *
 * The samples are those of a render: rays from a camera outside the box through it, n_pts evenly
 * spaced along each, in ray order, every sample looked up (as in a dense forward-facing field). The
 * lookup sums the eight corners' rows weighted as the kernel does, in float32; bfloat16 is widened
 * by a shift. Prints ns a sample per layout (min over rounds, layouts alternating) and the largest
 * difference of the bf16 lookups from the f32 ones, relative to the largest value.
 *
 *     cc -O3 -march=native benchmarks/table_layouts.c -o /tmp/table_layouts -lm && /tmp/table_layouts 128 114 89 16
 *     (arguments: vertices along x, y, z; points a ray; add -march=x86-64-v3 for the AVX2 build)
 *
 * BENCHMARKS.md, "A paper-setting trial per scene": whether a compact table reads fewer lines for less time.
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define ROW 16

typedef float vrow __attribute__((vector_size(4 * ROW)));
typedef uint16_t vhalf __attribute__((vector_size(2 * ROW)));
typedef uint32_t vwide __attribute__((vector_size(4 * ROW)));

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);  /* this thread's CPU time: the machine is shared */
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static uint16_t to_bf16(float x) {  /* round to nearest even */
    uint32_t bits;
    memcpy(&bits, &x, 4);
    return (uint16_t)((bits + 0x7fff + ((bits >> 16) & 1)) >> 16);
}

static inline __attribute__((always_inline)) vrow widen(vhalf h) {  /* bfloat16 -> float32: the high half of each word */
    vwide w = __builtin_convertvector(h, vwide) << 16;
    vrow r;
    memcpy(&r, &w, sizeof r);
    return r;
}

typedef struct { int64_t row; float w[8]; } Corner8;  /* a sample's cell: lowest corner, eight weights */

static void cell_of(const int64_t shape[3], const float p[3], Corner8 *c) {
    float frac[3];
    int64_t low[3];
    for (int a = 0; a < 3; a++) {
        float cells = (float)shape[a] - 1.0f, position = p[a] * cells, lowest = floorf(position);
        lowest = lowest < 0.0f ? 0.0f : lowest > cells - 1.0f ? cells - 1.0f : lowest;
        frac[a] = position - lowest, low[a] = (int64_t)lowest;
    }
    c->row = (low[2] * shape[1] + low[1]) * shape[0] + low[0];
    for (int k = 0; k < 8; k++)
        c->w[k] = (k & 4 ? frac[2] : 1 - frac[2]) * (k & 2 ? frac[1] : 1 - frac[1]) * (k & 1 ? frac[0] : 1 - frac[0]);
}

static vrow lookup_f32(const float *table, const int64_t shape[3], const Corner8 *c) {
    vrow sum = {0};
    for (int k = 0; k < 8; k++) {
        vrow row;
        memcpy(&row, table + (c->row + ((k >> 2) * shape[1] + ((k >> 1) & 1)) * shape[0] + (k & 1)) * ROW, sizeof row);
        sum += c->w[k] * row;
    }
    return sum;
}

static vrow lookup_bf16(const uint16_t *table, const int64_t shape[3], const Corner8 *c) {
    vrow sum = {0};
    for (int k = 0; k < 8; k++) {
        vhalf row;
        memcpy(&row, table + (c->row + ((k >> 2) * shape[1] + ((k >> 1) & 1)) * shape[0] + (k & 1)) * ROW, sizeof row);
        sum += c->w[k] * widen(row);
    }
    return sum;
}

static vrow lookup_pairs(const uint16_t *pairs, const int64_t shape[3], const Corner8 *c) {
    vrow sum = {0};
    for (int k = 0; k < 8; k += 2) {  /* one line: the x and x + 1 corners */
        const uint16_t *line = pairs + (c->row + ((k >> 2) * shape[1] + ((k >> 1) & 1)) * shape[0]) * 2 * ROW;
        vhalf low, high;
        memcpy(&low, line, sizeof low);
        memcpy(&high, line + ROW, sizeof high);
        sum += c->w[k] * widen(low) + c->w[k + 1] * widen(high);
    }
    return sum;
}

int main(int argc, char **argv) {
    int64_t shape[3] = {argc > 3 ? atol(argv[1]) : 128, argc > 3 ? atol(argv[2]) : 114, argc > 3 ? atol(argv[3]) : 89};
    int n_pts = argc > 4 ? atoi(argv[4]) : 16, n_rays = 200000, rounds = 7;
    int64_t vertices = shape[0] * shape[1] * shape[2];
    float *f32 = aligned_alloc(64, vertices * ROW * 4);
    uint16_t *bf16 = aligned_alloc(64, vertices * ROW * 2), *pairs = aligned_alloc(64, vertices * ROW * 4);
    Corner8 *cells = malloc(sizeof *cells * (size_t)n_rays * n_pts);
    if (!f32 || !bf16 || !pairs || !cells) return 1;
    srand(1);
    for (int64_t i = 0; i < vertices * ROW; i++) f32[i] = (float)rand() / RAND_MAX * 2.0f - 1.0f;
    for (int64_t i = 0; i < vertices * ROW; i++) bf16[i] = to_bf16(f32[i]);
    for (int64_t v = 0; v < vertices; v++) {  /* the last vertex's pair partner is never read */
        memcpy(pairs + v * 2 * ROW, bf16 + v * ROW, 2 * ROW);
        memcpy(pairs + v * 2 * ROW + ROW, bf16 + (v + 1 < vertices ? v + 1 : v) * ROW, 2 * ROW);
    }
    for (int r = 0; r < n_rays; r++) {  /* a camera at (0.5, 0.5, -1) looking along +z through the box [0, 1]^3 */
        float target[3] = {(float)rand() / RAND_MAX, (float)rand() / RAND_MAX, 1.0f}, origin[3] = {0.5f, 0.5f, -1.0f};
        for (int s = 0; s < n_pts; s++) {
            float t = 0.5f + 0.5f * (s + 0.5f) / n_pts, p[3];  /* inside the box: z from 0 to 1 */
            for (int a = 0; a < 3; a++) p[a] = origin[a] + (target[a] - origin[a]) * t;
            cell_of(shape, p, &cells[(size_t)r * n_pts + s]);
        }
    }
    size_t samples = (size_t)n_rays * n_pts;
    double best[3] = {1e30, 1e30, 1e30};
    float largest = 0.0f, diff_bf16 = 0.0f, diff_pairs = 0.0f;
    volatile float sink = 0.0f;
    for (int round = 0; round < rounds; round++) {
        for (int layout = 0; layout < 3; layout++) {
            double start = now();
            vrow total = {0};
            if (layout == 0)
                for (size_t i = 0; i < samples; i++) total += lookup_f32(f32, shape, &cells[i]);
            else if (layout == 1)
                for (size_t i = 0; i < samples; i++) total += lookup_bf16(bf16, shape, &cells[i]);
            else
                for (size_t i = 0; i < samples; i++) total += lookup_pairs(pairs, shape, &cells[i]);
            double ns = (now() - start) / samples * 1e9;
            best[layout] = ns < best[layout] ? ns : best[layout];
            sink += total[0];
        }
    }
    for (size_t i = 0; i < samples; i += 97) {
        vrow a = lookup_f32(f32, shape, &cells[i]), b = lookup_bf16(bf16, shape, &cells[i]),
             c = lookup_pairs(pairs, shape, &cells[i]);
        for (int k = 0; k < ROW; k++) {
            largest = fmaxf(largest, fabsf(a[k]));
            diff_bf16 = fmaxf(diff_bf16, fabsf(a[k] - b[k])), diff_pairs = fmaxf(diff_pairs, fabsf(a[k] - c[k]));
        }
    }
    printf("table %ldx%ldx%ld (%.0f MB f32), %d pts a ray: ns a sample f32 %.1f, bf16 %.1f (%.2fx), bf16-pair %.1f (%.2fx); "
           "bf16 largest difference %.2e (pairs %.2e) of values up to %.2f\n",
           (long)shape[0], (long)shape[1], (long)shape[2], vertices * ROW * 4 / 1048576.0, n_pts, best[0], best[1],
           best[0] / best[1], best[2], best[0] / best[2], diff_bf16, diff_pairs, largest);
    return sink == 12345.0f;
}
