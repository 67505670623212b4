/* The kernel's vector expf, log1pf, softplus and sigmoid (grid_render.c: exp_lanes, log1p_lanes,
 * softplus_lanes, sigmoid_lanes) against the scalar libm calls they replace: on every float (or
 * every STRIDE-th), the number of inputs whose result differs from libm's in any bit (NaNs alike
 * count as equal), then each one's time a value, vector and scalar.
 *
 *   cc -O3 -march=native -ffp-contract=off -fno-math-errno -std=gnu11 -Wno-psabi \
 *      -include nerfloc_core/render/native/grid_render.c benchmarks/vector_math.c -o /tmp/vector_math -lm
 *   /tmp/vector_math [STRIDE]      # 1 (every float, about 4 minutes) unless given
 *
 * Exits 1 if any result differs. tests/test_native.py runs it with a stride of 4099.
 */
#include <stdio.h>
#include <time.h>

static float softplus_scalar(float x) { return x > 20.0f ? x : log1pf(expf(x)); }
static float sigmoid_scalar(float x) { return 1.0f / (1.0f + expf(-x)); }

typedef struct {
    const char *name;
    vfloat (*lanes)(vfloat);
    float (*scalar)(float);
} Function;

static const Function FUNCTIONS[] = {
    {"expf", exp_lanes, expf}, {"log1pf", log1p_lanes, log1pf},
    {"softplus", softplus_lanes, softplus_scalar}, {"sigmoid", sigmoid_lanes, sigmoid_scalar}};

static double seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static int same(float a, float b) { return memcmp(&a, &b, sizeof a) == 0 || (a != a && b != b); }

int main(int argc, char **argv) {
    uint64_t stride = argc > 1 ? strtoull(argv[1], NULL, 10) : 1;
    if (stride < 1) stride = 1;
    int failed = 0;
    enum { N = 1 << 16, REPEATS = 50 };
    static float x[N], y[N];
    for (int i = 0; i < N; i++) x[i] = -30.0f + 60.0f * (float)((i * 40503u) % N) / N;  /* [-30, 30) */
    printf("BLOCK %d; every %llu-th float\n", BLOCK, (unsigned long long)stride);
    for (size_t k = 0; k < sizeof FUNCTIONS / sizeof FUNCTIONS[0]; k++) {
        const Function *fn = &FUNCTIONS[k];
        uint64_t differ = 0, checked = 0;
        for (uint64_t u = 0; u < (1ull << 32); u += stride * BLOCK) {
            vint bits;
            int lanes = 0;
            for (int s = 0; s < BLOCK && u + s * stride < (1ull << 32); s++, lanes++) bits[s] = (int32_t)(uint32_t)(u + s * stride);
            for (int s = lanes; s < BLOCK; s++) bits[s] = 0;
            vfloat in = (vfloat)bits, out = fn->lanes(in);
            for (int s = 0; s < lanes; s++, checked++)
                if (!same(out[s], fn->scalar(in[s]))) {
                    if (differ++ < 3) printf("  %s(%a): lanes %a, libm %a\n", fn->name, in[s], out[s], fn->scalar(in[s]));
                }
        }
        double start = seconds();
        for (int r = 0; r < REPEATS; r++)
            for (int i = 0; i < N; i += BLOCK) {
                vfloat v;
                memcpy(&v, x + i, sizeof v);
                v = fn->lanes(v);
                memcpy(y + i, &v, sizeof v);
            }
        double vector = (seconds() - start) / (REPEATS * (double)N) * 1e9;
        float check = y[N / 3];
        start = seconds();
        for (int r = 0; r < REPEATS; r++)
            for (int i = 0; i < N; i++) y[i] = fn->scalar(x[i] + (float)r * 0.0f);
        double scalar = (seconds() - start) / (REPEATS * (double)N) * 1e9;
        printf("%-9s %llu of %llu differ; %.2f ns a value in lanes, %.2f scalar (%g %g)\n", fn->name,
               (unsigned long long)differ, (unsigned long long)checked, vector, scalar, check, y[N / 3]);
        failed |= differ != 0;
    }
    return failed;
}
