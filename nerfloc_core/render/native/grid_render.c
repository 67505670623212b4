/* Render rays through a GridField in one pass: sample points, the trilinear lookup of density and
 * features, the colour MLP and alpha compositing, fused so that a sample's values never leave the
 * core's registers and caches (nerfloc_core/render/native/__init__.py builds and loads this file).
 *
 * It computes what the torch path computes (nerfloc_core/fields/grid.py: density_and_features,
 * colour_on_rays; nerfloc_core/render/compositing.py: render_samples, composite), in float32, in
 * the same order where the order is fixed; sums may round differently (tested to 1e-5 on colours).
 *
 * Only samples in occupied cells are looked up, and only those with sigma > 0 (hits) are
 * coloured. The rays of a call are taken in the Morton order of their middle sample (ray_order),
 * so that rays passing near one another (the same pixel seen from nearby poses) are rendered
 * together and share the table's cache lines: a ray's colour does not depend on the order. A group
 * of rays goes in three passes: its samples' cells (find_lookups); their lookups, a sample's eight
 * table rows summed as whole vectors (a row, ROW floats, is one 64-byte cache line), with the rows
 * of the lookup PREFETCH_AHEAD ahead asked for meanwhile, so that many lookups' cache misses overlap
 * (find_hits); then the colour MLP, its hits gathered across rays and taken PAIR * BLOCK at a time
 * channel-major (value[c][b][s]), so that each weight and each input loaded serves PAIR registers
 * of hits (colour_block). The softplus of the densities, the sigmoids of the colours and the alphas
 * are taken BLOCK at a time, through vector copies of glibc's expf and log1pf that give its results
 * bit for bit (exp_lanes, log1p_lanes). BLOCK is the target's vector width in floats: 16 with
 * AVX-512, 8 with AVX/AVX2, 4 otherwise (SSE, NEON), so that a block is one register and an AVX2
 * build does not work two 8-wide halves of each. Where the CPU's caches do not hold the table
 * (fern's 79 MB on a 16 MiB L3), these make a paper-setting trial's render about twice as fast, and
 * its table's cache misses from most of its time to a fifth or less (BENCHMARKS.md, "On the AVX2
 * EPYC").
 */
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#if defined(__AVX512F__)
#define BLOCK 16            /* lanes of a vector: samples looked up, or hits coloured, together */
#elif defined(__AVX__)
#define BLOCK 8
#else
#define BLOCK 4
#endif
#define ROW 16              /* floats a table row: density, features, zeros */
#define MAX_HIDDEN 128
#define GROUP_SAMPLES 2048  /* samples whose hits go through the MLP together */

/* BLOCK lanes of float (int), one register: GCC's and clang's vector extension. A table row, ROW
 * floats, is PIECES of them (one AVX-512 register, two AVX2 ones, four NEON ones). */
typedef float vfloat __attribute__((vector_size(4 * BLOCK)));
typedef int32_t vint __attribute__((vector_size(4 * BLOCK)));
#define PIECES (ROW / BLOCK)

typedef struct {
    const float *table;      /* (nz * ny * nx, width): density, features, zeros */
    int64_t width;           /* floats a row: ROW */
    int64_t n_features;      /* C */
    int64_t hidden;          /* H */
    int64_t shape[3];        /* vertices along x, y, z */
    float low[3];            /* box corner */
    float scale[3];          /* 2 / (high - low) */
    float density_scale, density_shift, min_sigma;
    const uint8_t *occupied; /* (nz - 1, ny - 1, nx - 1) cells, one bit each (little-endian bit order:
                              * cell i is bit i % 8 of byte i / 8), or 0 to evaluate every sample */
    const float *w1;         /* (H, C): the first layer's feature columns */
    const float *w2, *b2;    /* (H, H), (H,) */
    const float *w3, *b3;    /* (3, H), (3,) */
} GridField;

/* GridField's layout as this build lays it out, for the binding to check against its ctypes
 * Structure when it loads the library (grid_render.py: layout_problem): every member, in order. */
#define MEMBER(name) {#name, offsetof(GridField, name), sizeof(((GridField *)0)->name)}
static const struct { const char *name; size_t offset, size; } MEMBERS[] = {
    MEMBER(table), MEMBER(width), MEMBER(n_features), MEMBER(hidden), MEMBER(shape), MEMBER(low), MEMBER(scale),
    MEMBER(density_scale), MEMBER(density_shift), MEMBER(min_sigma), MEMBER(occupied), MEMBER(w1), MEMBER(w2),
    MEMBER(b2), MEMBER(w3), MEMBER(b3),
};
#undef MEMBER

/* sizeof(GridField) */
int64_t grid_field_size(void) { return sizeof(GridField); }

/* The number of GridField's members */
int64_t grid_field_members(void) { return sizeof(MEMBERS) / sizeof(MEMBERS[0]); }

/* Member i's name, with its offset and size in *offset and *size; NULL where i is out of range */
const char *grid_field_member(int64_t i, int64_t *offset, int64_t *size) {
    if (i < 0 || i >= grid_field_members()) return NULL;
    *offset = (int64_t)MEMBERS[i].offset, *size = (int64_t)MEMBERS[i].size;
    return MEMBERS[i].name;
}

typedef struct {
    int64_t row;    /* table row of the cell's lowest corner */
    float frac[3];  /* position inside the cell along x, y, z */
    int evaluated;  /* 0: sigma is exactly 0 here (outside the box, or an empty cell) */
    int inside;     /* inside the box */
} Cell;

/* The cell of point p (box coords as grid.box_coords, cell as grid.density_and_features). */
static inline Cell cell_of(const GridField *f, const float p[3]) {
    Cell cell;
    int64_t low[3];
    cell.inside = 1;
    for (int a = 0; a < 3; a++) {
        float coord = (p[a] - f->low[a]) * f->scale[a] - 1.0f;
        cell.inside &= fabsf(coord) <= 1.0f;
        float cells = (float)f->shape[a] - 1.0f;
        float position = (coord + 1.0f) * (0.5f * cells);
        float lowest = floorf(position);
        lowest = lowest >= 0.0f ? lowest : 0.0f;  /* (a NaN point: cell 0, outside the box, never a hit) */
        lowest = lowest <= cells - 1.0f ? lowest : cells - 1.0f;
        cell.frac[a] = position - lowest;
        low[a] = (int64_t)lowest;
    }
    int64_t nx = f->shape[0], ny = f->shape[1];
    cell.row = (low[2] * ny + low[1]) * nx + low[0];
    cell.evaluated = 1;
    if (f->occupied) {
        int64_t index = (low[2] * (ny - 1) + low[1]) * (nx - 1) + low[0];
        cell.evaluated = cell.inside && (f->occupied[index >> 3] >> (index & 7) & 1);
    }
    return cell;
}

static inline void point_on_ray(const float *origin, const float *direction, float depth, float p[3]) {
    for (int a = 0; a < 3; a++) p[a] = origin[a] + direction[a] * depth;
}

/* x in every lane: a broadcast (x - 0 is x exactly; written as a loop over the lanes, GCC built it
 * from eight inserts) */
static inline vfloat splat(float x) { return x - (vfloat){0.0f}; }
/* the float whose bits are bits, in every lane */
static inline vfloat bits_lanes(int32_t bits) { return (vfloat)((vint){0} + bits); }
/* mask's lanes (all ones) of yes, the others of no */
static inline vfloat choose(vint mask, vfloat yes, vfloat no) {
    return (vfloat)((mask & (vint)yes) | (~mask & (vint)no));
}
/* y, with mask's lanes the scalar function of x's */
static inline vfloat libm_where(vint mask, float (*function)(float), vfloat x, vfloat y) {
    for (int s = 0; s < BLOCK; s++)
        if (mask[s]) y[s] = function(x[s]);
    return y;
}

/* expf and log1pf of BLOCK lanes at once, bitwise glibc's, whose scalar calls were a fifth of a fern
 * render. exp_lanes is glibc's expf (2.27 on, the FMA build its x86-64 ifunc picks on a CPU with FMA
 * and AVX2; from ARM's optimized-routines): x = k ln2 / 32 + r, a table of 2^(i/32) and a cubic in r,
 * in double. log1p_lanes is glibc's log1pf (fdlibm's, up to 2.40): 1 + x = 2^k (1 + f), a
 * correction c and a degree-7 polynomial in s = f / (2 + f), in float. The lanes that glibc takes
 * off its main path and these do not (for exp: x infinite, nan, above 88.72 or in [-103.97, -103.28);
 * for log1p: x < 0, x >= 2^53 or f = 0) call the scalar function. Where the build is not for such a
 * glibc on x86-64 (and, for exp, not an FMA build), each lane calls libm. Checked against libm on
 * every float (benchmarks/vector_math.c) and in tests/test_native.py. */
#if defined(__x86_64__) && defined(__GLIBC__) && (__GLIBC__ > 2 || __GLIBC_MINOR__ >= 27) && defined(__FMA__)
typedef double vdouble __attribute__((vector_size(8 * BLOCK)));

static inline double double_of_bits(uint64_t bits) {
    double d;
    memcpy(&d, &bits, sizeof d);
    return d;
}

static const uint64_t EXP2_TABLE[32] = {  /* glibc's __exp2f_data.tab: bits of 2^(i/32), less i << 47 */
    0x3ff0000000000000, 0x3fefd9b0d3158574, 0x3fefb5586cf9890f, 0x3fef9301d0125b51, 0x3fef72b83c7d517b,
    0x3fef54873168b9aa, 0x3fef387a6e756238, 0x3fef1e9df51fdee1, 0x3fef06fe0a31b715, 0x3feef1a7373aa9cb,
    0x3feedea64c123422, 0x3feece086061892d, 0x3feebfdad5362a27, 0x3feeb42b569d4f82, 0x3feeab07dd485429,
    0x3feea47eb03a5585, 0x3feea09e667f3bcd, 0x3fee9f75e8ec5f74, 0x3feea11473eb0187, 0x3feea589994cce13,
    0x3feeace5422aa0db, 0x3feeb737b0cdc5e5, 0x3feec49182a3f090, 0x3feed503b23e255d, 0x3feee89f995ad3ad,
    0x3feeff76f2fb5e47, 0x3fef199bdd85529c, 0x3fef3720dcef9069, 0x3fef5818dcfba487, 0x3fef7c97337b9b5f,
    0x3fefa4afa2a490da, 0x3fefd0765b6e4540};

static inline vfloat exp_lanes(vfloat x) {
    const double inv_ln2_32 = double_of_bits(0x40471547652b82fe), shift = double_of_bits(0x4338000000000000);
    const double c0 = double_of_bits(0x3ebc6af84b912394), c1 = double_of_bits(0x3f2ebfce50fac4f3),
                 c2 = double_of_bits(0x3f962e42ff0c52d6);
    /* |x| >= 88 takes glibc's special cases: below -0x1.9fe368p6 (-103.97) 0, up to -0x1.9d1d9ep6
     * (-103.28) 2^-149 (left to expf here), then the main path up to 0x1.62e42ep6 (88.72) */
    vint special = (((vint)x >> 20) & 0x7ff) > 0x42a;
    vint zero = x < splat(-0x1.9fe368p6f), main_path = (x >= splat(-0x1.9d1d9ep6f)) & (x <= splat(0x1.62e42ep6f));
    vint scalar = special & ~zero & ~main_path;
    vfloat y;
    for (int s = 0; s < BLOCK; s++) {
        double xd = x[s], kd = fma(inv_ln2_32, xd, shift);
        uint64_t ki;
        memcpy(&ki, &kd, sizeof ki);
        kd -= shift;
        double r = fma(inv_ln2_32, xd, -kd), scale = double_of_bits(EXP2_TABLE[ki % 32] + (ki << 47));
        double p = fma(fma(r, c0, c1), r * r, fma(r, c2, 1.0));
        y[s] = (float)(p * scale);
    }
    return libm_where(scalar, expf, x, choose(zero, splat(0.0f), y));
}
#else
static inline vfloat exp_lanes(vfloat x) { return libm_where(~(vint){0}, expf, x, x); }
#endif

#if defined(__x86_64__) && defined(__GLIBC__) && __GLIBC__ == 2 && __GLIBC_MINOR__ <= 40
static inline vfloat log1p_lanes(vfloat x) {
    const vfloat one = splat(1.0f);
    vint hx = (vint)x;
    vint below = hx <= 0x3ed413d6;  /* x < 0.41422 (x >= 2^-29 here): k = 0, f = x */
    vfloat u = x + one;
    vint hu = (vint)u, k = (hu >> 23) - 127;
    vfloat c = choose(k > 0, one - (u - x), x - (u - one)) / u;
    hu &= 0x7fffff;
    vint upper = hu > 0x3504f6;     /* 1 + f from [sqrt(2) / 2, 1) rather than [1, sqrt(2)) */
    vfloat normal = (vfloat)((upper & (hu | 0x3f000000)) | (~upper & (hu | 0x3f800000)));
    k = ~below & (k + (upper & 1));
    vint f_zero = ~below & (((upper & ((0x800000 - hu) >> 2)) | (~upper & hu)) == 0);
    vfloat f = choose(below, x, normal - one);
    vfloat hfsq = (splat(0.5f) * f) * f, s = f / (splat(2.0f) + f), z = s * s;
    vfloat R = bits_lanes(0x3e178897);  /* Lp7, ..., Lp1 */
    R = R * z + bits_lanes(0x3e1cd04f), R = R * z + bits_lanes(0x3e3a3325), R = R * z + bits_lanes(0x3e638e29);
    R = R * z + bits_lanes(0x3e924925), R = R * z + bits_lanes(0x3ecccccd), R = R * z + bits_lanes(0x3f2aaaab);
    vfloat t = (R * z + hfsq) * s, kf = __builtin_convertvector(k, vfloat);
    vfloat with_k = bits_lanes(0x3f317180) * kf - ((hfsq - ((kf * bits_lanes(0x3717f7d1) + c) + t)) - f);
    vfloat y = choose(k == 0, f - (hfsq - t), with_k);
    vint tiny = (hx >= 0) & (hx < 0x31000000);  /* 0 <= x < 2^-29: x - x^2 / 2, and below 2^-54 x */
    y = choose(tiny, choose(hx < 0x24800000, x, x - (x * x) * splat(0.5f)), y);
    return libm_where((hx < 0) | (hx > 0x59ffffff) | f_zero, log1pf, x, y);
}
#else
static inline vfloat log1p_lanes(vfloat x) { return libm_where(~(vint){0}, log1pf, x, x); }
#endif

/* softplus (x above 20: x itself) and the sigmoid, in every lane as one lane alone would compute them */
static inline vfloat softplus_lanes(vfloat x) {
    vint linear = x > splat(20.0f);
    return choose(linear, x, log1p_lanes(exp_lanes(choose(linear, splat(0.0f), x))));
}
static inline vfloat sigmoid_lanes(vfloat x) { return splat(1.0f) / (splat(1.0f) + exp_lanes(-x)); }

/* w * x + acc in every lane, rounded once (the build turns contraction off, so that the rest
 * rounds as torch's separate operations do) */
static inline vfloat fma_lanes(float w, vfloat x, vfloat acc) {
    for (int s = 0; s < BLOCK; s++) acc[s] = fmaf(w, x[s], acc[s]);
    return acc;
}

static inline vfloat relu(vfloat x) {
    vint positive = x > (vfloat){0.0f};  /* lanes all ones where x > 0 */
    return (vfloat)((vint)x & positive);
}

static inline vfloat load_lanes(const float *x) {
    vfloat v;
    memcpy(&v, x, sizeof v);
    return v;
}

/* sum (PIECES registers): the trilinear interpolation of the table at a cell, density then
 * features (ROW floats), each float the eight corners' rows multiply-added in turn. */
static inline void interpolate(const GridField *f, const Cell *cell, vfloat sum[PIECES]) {
    int64_t nx = f->shape[0], ny = f->shape[1];
    const float *frac = cell->frac;
    float wx[2] = {1.0f - frac[0], frac[0]}, wy[2] = {1.0f - frac[1], frac[1]}, wz[2] = {1.0f - frac[2], frac[2]};
    for (int p = 0; p < PIECES; p++) sum[p] = (vfloat){0.0f};
    for (int dz = 0; dz < 2; dz++)
        for (int dy = 0; dy < 2; dy++)
            for (int dx = 0; dx < 2; dx++) {
                const float *row = f->table + (cell->row + (dz * ny + dy) * nx + dx) * ROW;
                float weight = wz[dz] * wy[dy] * wx[dx];
                for (int p = 0; p < PIECES; p++) sum[p] = fma_lanes(weight, load_lanes(row + p * BLOCK), sum[p]);
            }
}

/* Keeps v in a register: loaded once, not again as each multiply-add's memory operand (x86 and
 * AArch64 name their vector registers "x"; elsewhere the compiler decides) */
#if defined(__x86_64__) || defined(__i386__) || defined(__aarch64__)
#define IN_REGISTER(v) __asm__("" : "+x"(v))
#else
#define IN_REGISTER(v) (void)0
#endif

#define PAIR 2  /* vectors of hits coloured together (x0, x1 below): each weight loaded serves PAIR * BLOCK hits */

/* Layer outputs j..j+3 (weights w (outputs, n_in), bias-free) on x[i][0..1], i < n_in, of two
 * blocks of hits: eight accumulators in registers, so that each weight and each x[i] is loaded
 * once for all of them. */
#define FOUR_OUTPUTS(w, n_in, j, x, a)                                                       \
    vfloat a[4][PAIR] = {{{0.0f}}};                                                          \
    for (int64_t i = 0; i < (n_in); i++) {                                                   \
        vfloat x0 = (x)[i][0], x1 = (x)[i][1];                                               \
        IN_REGISTER(x0); IN_REGISTER(x1);                                                    \
        float w0 = (w)[((j) + 0) * (n_in) + i], w1 = (w)[((j) + 1) * (n_in) + i];            \
        float w2 = (w)[((j) + 2) * (n_in) + i], w3 = (w)[((j) + 3) * (n_in) + i];            \
        a[0][0] = fma_lanes(w0, x0, a[0][0]), a[0][1] = fma_lanes(w0, x1, a[0][1]);          \
        a[1][0] = fma_lanes(w1, x0, a[1][0]), a[1][1] = fma_lanes(w1, x1, a[1][1]);          \
        a[2][0] = fma_lanes(w2, x0, a[2][0]), a[2][1] = fma_lanes(w2, x1, a[2][1]);          \
        a[3][0] = fma_lanes(w3, x0, a[3][0]), a[3][1] = fma_lanes(w3, x1, a[3][1]);          \
    }

/* A block's rays: each run of lanes on one ray, as that ray's direction terms (H,) and the mask
 * of the lanes from the run's first on. */
typedef struct {
    int n;
    const float *terms[BLOCK];
    vint from[BLOCK];
} Runs;

static void block_runs(const int64_t lane_ray[BLOCK], int64_t H, const float *ray_terms, Runs *runs) {
    vint lane;
    for (int s = 0; s < BLOCK; s++) lane[s] = s;
    runs->n = 0;
    for (int s = 0; s < BLOCK; s++)
        if (s == 0 || lane_ray[s] != lane_ray[s - 1]) {
            runs->terms[runs->n] = ray_terms + H * lane_ray[s];
            runs->from[runs->n++] = lane >= s;
        }
}

/* Hidden unit j's direction term in each lane of a block: the first run's broadcast, each later
 * run's blended in over its lanes. */
static inline vfloat ray_terms_of(const Runs *runs, int64_t j) {
    vfloat term = splat(runs->terms[0][j]);
    for (int r = 1; r < runs->n; r++)
        term = (vfloat)(((vint)splat(runs->terms[r][j]) & runs->from[r]) | ((vint)term & ~runs->from[r]));
    return term;
}

/* logit[k][b][s]: the colour before its sigmoid, of the colour MLP at PAIR blocks of hits'
 * features value[1 + c][b][s]; lane s of block b is a hit on ray lane_ray[b * BLOCK + s] (a ray's
 * lanes consecutive), whose direction term (first-layer bias included) is ray_terms[that ray]
 * (H,). Each lane gets the operations, in the order, of a hit alone. */
static void colour_block(const GridField *f, const vfloat value[ROW][PAIR], const int64_t lane_ray[PAIR * BLOCK],
                         const float *ray_terms, vfloat logit[3][PAIR]) {
    int64_t C = f->n_features, H = f->hidden;
    vfloat h1[MAX_HIDDEN][PAIR], h2[MAX_HIDDEN][PAIR];
    Runs runs[PAIR];
    for (int b = 0; b < PAIR; b++) block_runs(lane_ray + b * BLOCK, H, ray_terms, &runs[b]);
    for (int64_t j = 0; j < H; j += 4) {
        FOUR_OUTPUTS(f->w1, C, j, value + 1, a)
        for (int k = 0; k < 4; k++)
            for (int b = 0; b < PAIR; b++) h1[j + k][b] = relu(a[k][b] + ray_terms_of(&runs[b], j + k));
    }
    for (int64_t j = 0; j < H; j += 4) {
        FOUR_OUTPUTS(f->w2, H, j, h1, a)
        for (int k = 0; k < 4; k++)
            for (int b = 0; b < PAIR; b++) h2[j + k][b] = relu(a[k][b] + f->b2[j + k]);
    }
    /* the last layer's three outputs (r, g, b) of the two blocks, named so that they stay in registers */
    vfloat r0 = {0.0f}, r1 = {0.0f}, g0 = {0.0f}, g1 = {0.0f}, b0 = {0.0f}, b1 = {0.0f};
    for (int64_t i = 0; i < H; i++) {
        vfloat x0 = h2[i][0], x1 = h2[i][1];
        IN_REGISTER(x0);
        IN_REGISTER(x1);
        float wr = f->w3[i], wg = f->w3[H + i], wb = f->w3[2 * H + i];
        r0 = fma_lanes(wr, x0, r0), r1 = fma_lanes(wr, x1, r1);
        g0 = fma_lanes(wg, x0, g0), g1 = fma_lanes(wg, x1, g1);
        b0 = fma_lanes(wb, x0, b0), b1 = fma_lanes(wb, x1, b1);
    }
    vfloat out[3][PAIR] = {{r0, r1}, {g0, g1}, {b0, b1}};
    for (int k = 0; k < 3; k++)
        for (int b = 0; b < PAIR; b++) logit[k][b] = value[1 + k][b] + (out[k][b] + f->b3[k]);
}

/* A sample with sigma > 0: its interpolated row, where it is, its alpha and its colour. */
typedef struct {
    float row[ROW] __attribute__((aligned(64)));
    int64_t ray, sample;
    float sigma, alpha, rgb[3];
} Hit;

/* A sample to look up: its cell, and where it lies. */
typedef struct {
    Cell cell;
    int64_t ray, sample;
} Lookup;

/* The samples of ray r in cells it evaluates (occupied, inside the box) appended to lookups[*n];
 * their number added to evaluated[r]. */
static void find_lookups(const GridField *f, int64_t r, int64_t n_pts, const float *origins, const float *directions,
                         const float *depths, Lookup *lookups, int64_t *n, int64_t *evaluated) {
    int64_t kept = *n;
    for (int64_t s = 0; s < n_pts; s++) {
        float p[3];
        point_on_ray(origins + 3 * r, directions + 3 * r, depths[n_pts * r + s], p);
        Cell cell = cell_of(f, p);
        if (cell.evaluated) lookups[kept].cell = cell, lookups[kept].ray = r, lookups[kept++].sample = s;
    }
    evaluated[r] += kept - *n;
    *n = kept;
}

#define PREFETCH_AHEAD 8  /* lookups ahead whose table rows are prefetched */

/* Ask for the eight table rows of a cell ahead of their use. */
static inline void prefetch_rows(const GridField *f, const Cell *cell) {
    int64_t nx = f->shape[0], ny = f->shape[1];
    for (int dz = 0; dz < 2; dz++)
        for (int dy = 0; dy < 2; dy++) {
            const float *row = f->table + (cell->row + (dz * ny + dy) * nx) * ROW;
            __builtin_prefetch(row, 0, 3), __builtin_prefetch(row + ROW, 0, 3);
        }
}

/* The hits (sigma > 0) of lookups (n,): hits[0..*m - 1] (hits has room for n). Every lookup is
 * interpolated into hits[i], the rows of the lookup PREFETCH_AHEAD ahead asked for meanwhile, so
 * that many lookups' cache misses overlap (on a CPU whose caches do not hold the table, most of a
 * forward-facing scene's time); then their sigmas, BLOCK at a time; then the hits are kept. */
static void find_hits(const GridField *f, const Lookup *lookups, int64_t n, Hit *hits, int64_t *m) {
    for (int64_t i = 0; i < n; i++) {
        if (i + PREFETCH_AHEAD < n) prefetch_rows(f, &lookups[i + PREFETCH_AHEAD].cell);
        vfloat row[PIECES];
        interpolate(f, &lookups[i].cell, row);
        memcpy(hits[i].row, row, sizeof row);
        hits[i].ray = lookups[i].ray, hits[i].sample = lookups[i].sample;
    }
    for (int64_t i = 0; i < n; i += BLOCK) {
        vfloat density = {0.0f};
        for (int s = 0; s < BLOCK && i + s < n; s++) density[s] = hits[i + s].row[0];
        vfloat sigma = f->density_scale * softplus_lanes(density + f->density_shift);
        for (int s = 0; s < BLOCK && i + s < n; s++) hits[i + s].sigma = sigma[s];
    }
    *m = 0;
    for (int64_t i = 0; i < n; i++) {
        if (!lookups[i].cell.inside || hits[i].sigma < f->min_sigma) continue;  /* sigma exactly 0 */
        if (*m != i) hits[*m] = hits[i];
        ++*m;
    }
}

/* The colours (the MLP's logits through the sigmoid) of hits[start..start + PAIR * BLOCK - 1]
 * (those below m). */
static void colour_hits(const GridField *f, Hit *hits, int64_t start, int64_t m, const float *ray_terms) {
    int n = m - start < PAIR * BLOCK ? (int)(m - start) : PAIR * BLOCK;
    vfloat value[ROW][PAIR], logit[3][PAIR];
    int64_t lane_ray[PAIR * BLOCK];
    for (int s = 0; s < PAIR * BLOCK; s++) lane_ray[s] = hits[start + (s < n ? s : n - 1)].ray;  /* spare lanes: the last */
    for (int c = 0; c <= f->n_features; c++)
        for (int s = 0; s < PAIR * BLOCK; s++) value[c][s / BLOCK][s % BLOCK] = s < n ? hits[start + s].row[c] : 0.0f;
    colour_block(f, value, lane_ray, ray_terms, logit);
    for (int k = 0; k < 3; k++)
        for (int b = 0; b < PAIR; b++) logit[k][b] = sigmoid_lanes(logit[k][b]);
    for (int s = 0; s < n; s++)
        for (int k = 0; k < 3; k++) hits[start + s].rgb[k] = logit[k][s / BLOCK][s % BLOCK];
}

/* Each hit's alpha, 1 - exp(-sigma delta |d|), BLOCK hits at a time; delta is the depth to the ray's
 * next sample (1e10 after its last). */
static void alphas(Hit *hits, int64_t m, int64_t n_pts, const float *depths, const float *norms) {
    for (int64_t i = 0; i < m; i += BLOCK) {
        vfloat exponent = {0.0f};
        for (int s = 0; s < BLOCK && i + s < m; s++) {
            const Hit *hit = hits + i + s;
            const float *depth = depths + n_pts * hit->ray;
            float delta = hit->sample + 1 < n_pts ? depth[hit->sample + 1] - depth[hit->sample] : 1e10f;
            exponent[s] = -hit->sigma * delta * norms[hit->ray];
        }
        vfloat alpha = splat(1.0f) - exp_lanes(exponent);
        for (int s = 0; s < BLOCK && i + s < m; s++) hits[i + s].alpha = alpha[s];
    }
}

/* The colours of rays order[0..n_rays - 1] (colours[3 * r..3 * r + 2] for ray r) from their hits
 * (m,), which lie in that order: the samples without one add nothing (alpha 0; (1 - 0) + 1e-10
 * rounds to 1 in float32). */
static void composite(const Hit *hits, int64_t m, const int64_t *order, int64_t n_rays, int white_background,
                      float *colours) {
    const Hit *hit = hits, *end = hits + m;
    for (int64_t i = 0; i < n_rays; i++) {
        int64_t r = order[i];
        float transmittance = 1.0f, weight_sum = 0.0f, colour[3] = {0.0f, 0.0f, 0.0f};
        for (; hit < end && hit->ray == r; hit++) {
            float weight = hit->alpha * transmittance;
            for (int k = 0; k < 3; k++) colour[k] += weight * hit->rgb[k];
            weight_sum += weight;
            transmittance *= (1.0f - hit->alpha) + 1e-10f;
        }
        for (int k = 0; k < 3; k++) colours[3 * r + k] = white_background ? colour[k] + (1.0f - weight_sum) : colour[k];
    }
}

#define KEY_BITS 10  /* bits of each coordinate in the rays' order key */

/* Coordinate c in [-1, 1] as KEY_BITS bits (outside, and NaN: clamped), spread out to every third bit. */
static inline uint32_t spread_bits(float c) {
    float q = (c + 1.0f) * (float)(1 << (KEY_BITS - 1));
    uint32_t x = q > 0.0f ? (q < (float)((1 << KEY_BITS) - 1) ? (uint32_t)q : (1 << KEY_BITS) - 1) : 0;
    x = (x | x << 16) & 0x030000FF;
    x = (x | x << 8) & 0x0300F00F;
    x = (x | x << 4) & 0x030C30C3;
    return (x | x << 2) & 0x09249249;
}

/* The Morton code (x, y, z bits interleaved, 3 * KEY_BITS bits) of point p's box coordinates. */
static inline uint32_t morton_key(const GridField *f, const float p[3]) {
    uint32_t key = 0;
    for (int a = 0; a < 3; a++) key |= spread_bits((p[a] - f->low[a]) * f->scale[a] - 1.0f) << a;
    return key;
}

/* order (n_rays,): the rays sorted by the Morton code of their middle sample (ties: by index), so
 * that rays passing near one another are rendered together and share the table's cache lines (a
 * ray's colour does not depend on the order). keys, spare (n_rays,) are scratch. A radix sort,
 * KEY_BITS bits a pass. */
static void ray_order(const GridField *f, int64_t n_rays, int64_t n_pts, const float *origins, const float *directions,
                      const float *depths, uint32_t *keys, int64_t *spare, int64_t *order) {
    for (int64_t r = 0; r < n_rays; r++) {
        float p[3];
        point_on_ray(origins + 3 * r, directions + 3 * r, depths[n_pts * r + n_pts / 2], p);
        keys[r] = morton_key(f, p);
        order[r] = r;
    }
    for (int shift = 0; shift < 3 * KEY_BITS; shift += KEY_BITS) {
        int64_t start[(1 << KEY_BITS) + 1] = {0};
        for (int64_t i = 0; i < n_rays; i++) start[(keys[order[i]] >> shift & ((1 << KEY_BITS) - 1)) + 1]++;
        for (int d = 0; d < 1 << KEY_BITS; d++) start[d + 1] += start[d];
        for (int64_t i = 0; i < n_rays; i++) spare[start[keys[order[i]] >> shift & ((1 << KEY_BITS) - 1)]++] = order[i];
        memcpy(order, spare, sizeof(int64_t) * n_rays);
    }
}

/* Colours (n_rays, 3) of rays origins + depth * directions ((n_rays, 3) each) at depths
 * (n_rays, n_pts), composited as renderer.composite (white background if asked) with ray lengths
 * norms (n_rays,) and direction terms ray_terms (n_rays, H); evaluated (n_rays,): the samples
 * whose density was looked up. Returns 0; -1 for sizes the kernel lacks (rows other than ROW
 * floats, more than MAX_HIDDEN hidden units or not a multiple of 4, under 3 features, no samples);
 * -2 where the hits' buffer cannot be allocated. */
int render_rays(const GridField *f, int64_t n_rays, int64_t n_pts, const float *origins, const float *directions,
                const float *depths, const float *norms, const float *ray_terms, int white_background,
                float *colours, int64_t *evaluated) {
    if (f->width != ROW || f->n_features + 1 > ROW || f->n_features < 3 || f->hidden > MAX_HIDDEN || f->hidden % 4 ||
        n_pts < 1)
        return -1;
    /* Rays go in groups of about GROUP_SAMPLES samples, in ray_order: every hit of a group is found,
     * then coloured (PAIR * BLOCK hits at a time, whichever rays they lie on), then composited. Colouring
     * while the next group is found was no faster (BENCHMARKS.md, "A paper-setting trial per scene"). */
    int64_t group = n_pts >= GROUP_SAMPLES ? 1 : GROUP_SAMPLES / n_pts;
    Hit *hits = aligned_alloc(_Alignof(Hit), sizeof(Hit) * group * n_pts);
    Lookup *lookups = malloc(sizeof(Lookup) * group * n_pts);
    uint32_t *keys = malloc(sizeof(uint32_t) * n_rays);
    int64_t *order = malloc(sizeof(int64_t) * n_rays), *spare = malloc(sizeof(int64_t) * n_rays);
    if (!hits || !lookups || !keys || !order || !spare) {
        free(hits), free(lookups), free(keys), free(order), free(spare);
        return -2;
    }
    ray_order(f, n_rays, n_pts, origins, directions, depths, keys, spare, order);
    for (int64_t r = 0; r < n_rays; r++) evaluated[r] = 0;
    for (int64_t first = 0; first < n_rays; first += group) {
        int64_t rays = n_rays - first < group ? n_rays - first : group, n = 0, m = 0;
        for (int64_t i = first; i < first + rays; i++)
            find_lookups(f, order[i], n_pts, origins, directions, depths, lookups, &n, evaluated);
        find_hits(f, lookups, n, hits, &m);
        for (int64_t start = 0; start < m; start += PAIR * BLOCK) colour_hits(f, hits, start, m, ray_terms);
        alphas(hits, m, n_pts, depths, norms);
        composite(hits, m, order + first, rays, white_background, colours);
    }
    free(hits), free(lookups), free(keys), free(order), free(spare);
    return 0;
}
