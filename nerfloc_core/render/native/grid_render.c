/* Render rays through a GridField in one pass: sample points, the trilinear lookup of density and
 * features, the colour MLP and alpha compositing, fused so that a sample's values never leave the
 * core's registers and caches (nerfloc_core/render/native/__init__.py builds and loads this file).
 *
 * It computes what the torch path computes (nerfloc_core/fields/grid.py: density_and_features,
 * colour_on_rays; nerfloc_core/render/compositing.py: render_samples, composite), in float32, in
 * the same order where the order is fixed; sums may round differently (tested to 1e-5 on colours).
 *
 * Only samples in occupied cells are looked up, and only those with sigma > 0 (hits) are
 * coloured: a sample's eight table rows are summed as whole vectors (a row, ROW floats, is one
 * 64-byte cache line); hits are gathered across rays and taken BLOCK at a time channel-major
 * (value[c][s]), so that each multiply-add of the MLP serves BLOCK hits. BLOCK is the target's
 * vector width in floats: 16 with AVX-512, 8 with AVX/AVX2, 4 otherwise (SSE, NEON), so that a
 * block is one register and an AVX2 build does not work two 8-wide halves of each. On a forward-facing
 * scene the eight rows' cache misses are most of the time; software prefetching did not help
 * (BENCHMARKS.md, "A paper-setting trial per scene").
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

/* BLOCK lanes of float (int), one register; and a table row, ROW floats (one AVX-512 register,
 * two AVX2 ones, four NEON ones): GCC's and clang's vector extension */
typedef float vfloat __attribute__((vector_size(4 * BLOCK)));
typedef int32_t vint __attribute__((vector_size(4 * BLOCK)));
typedef float vrow __attribute__((vector_size(4 * ROW)));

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

static inline float softplus(float x) { return x > 20.0f ? x : log1pf(expf(x)); }
static inline float sigmoid(float x) { return 1.0f / (1.0f + expf(-x)); }

/* w * x + acc in every lane, rounded once (the build turns contraction off, so that the rest
 * rounds as torch's separate operations do) */
static inline vfloat fma_lanes(float w, vfloat x, vfloat acc) {
    for (int s = 0; s < BLOCK; s++) acc[s] = fmaf(w, x[s], acc[s]);
    return acc;
}

static inline vrow fma_row(float w, vrow x, vrow acc) {
    for (int c = 0; c < ROW; c++) acc[c] = fmaf(w, x[c], acc[c]);
    return acc;
}

static inline vfloat relu(vfloat x) {
    vint positive = x > (vfloat){0.0f};  /* lanes all ones where x > 0 */
    return (vfloat)((vint)x & positive);
}

static inline vrow load_row(const float *row) {
    vrow v;
    memcpy(&v, row, sizeof v);
    return v;
}

/* The trilinear interpolation of the table at a cell: density, then features (ROW floats). */
static inline vrow interpolate(const GridField *f, const Cell *cell) {
    int64_t nx = f->shape[0], ny = f->shape[1];
    const float *frac = cell->frac;
    float wx[2] = {1.0f - frac[0], frac[0]}, wy[2] = {1.0f - frac[1], frac[1]}, wz[2] = {1.0f - frac[2], frac[2]};
    vrow sum = {0.0f};
    for (int dz = 0; dz < 2; dz++)
        for (int dy = 0; dy < 2; dy++)
            for (int dx = 0; dx < 2; dx++) {
                const float *row = f->table + (cell->row + (dz * ny + dy) * nx + dx) * ROW;
                sum = fma_row(wz[dz] * wy[dy] * wx[dx], load_row(row), sum);
            }
    return sum;
}

/* Layer outputs j..j+3 (weights w (outputs, n_in), bias-free) on x[i], i < n_in; four
 * accumulators in registers, each x[i] loaded once for all four */
#define FOUR_OUTPUTS(w, n_in, j, x, a0, a1, a2, a3)                                         \
    vfloat a0 = {0.0f}, a1 = {0.0f}, a2 = {0.0f}, a3 = {0.0f};                               \
    for (int64_t i = 0; i < (n_in); i++) {                                                   \
        vfloat xi = (x)[i];                                                                  \
        a0 = fma_lanes((w)[((j) + 0) * (n_in) + i], xi, a0);                                 \
        a1 = fma_lanes((w)[((j) + 1) * (n_in) + i], xi, a1);                                 \
        a2 = fma_lanes((w)[((j) + 2) * (n_in) + i], xi, a2);                                 \
        a3 = fma_lanes((w)[((j) + 3) * (n_in) + i], xi, a3);                                 \
    }

/* logit[k][s]: the colour before its sigmoid, of the colour MLP at a block's features
 * value[1 + c][s]; lane s is a sample of ray lane_ray[s] (non-decreasing), whose direction term
 * (first-layer bias included) is ray_terms[lane_ray[s]] (H,). */
static void colour_block(const GridField *f, const vfloat value[ROW], const int64_t lane_ray[BLOCK],
                         const float *ray_terms, vfloat logit[3]) {
    int64_t C = f->n_features, H = f->hidden;
    vfloat h1[MAX_HIDDEN], h2[MAX_HIDDEN];
    for (int64_t j = 0; j < H; j += 4) {
        FOUR_OUTPUTS(f->w1, C, j, value + 1, a0, a1, a2, a3)
        h1[j] = a0, h1[j + 1] = a1, h1[j + 2] = a2, h1[j + 3] = a3;
    }
    vint lane;
    for (int s = 0; s < BLOCK; s++) lane[s] = s;
    for (int first = 0, last; first < BLOCK; first = last) {  /* each run of lanes of one ray */
        for (last = first + 1; last < BLOCK && lane_ray[last] == lane_ray[first]; last++) {}
        vint mine = (lane >= first) & (lane < last);
        const float *term = ray_terms + H * lane_ray[first];
        for (int64_t j = 0; j < H; j++) h1[j] += (vfloat)((vint)((vfloat){0.0f} + term[j]) & mine);  /* + 0 elsewhere */
    }
    for (int64_t j = 0; j < H; j++) h1[j] = relu(h1[j]);
    for (int64_t j = 0; j < H; j += 4) {
        FOUR_OUTPUTS(f->w2, H, j, h1, a0, a1, a2, a3)
        h2[j] = relu(a0 + f->b2[j]), h2[j + 1] = relu(a1 + f->b2[j + 1]);
        h2[j + 2] = relu(a2 + f->b2[j + 2]), h2[j + 3] = relu(a3 + f->b2[j + 3]);
    }
    vfloat out[3] = {{0.0f}, {0.0f}, {0.0f}};
    for (int64_t i = 0; i < H; i++)
        for (int k = 0; k < 3; k++) out[k] = fma_lanes(f->w3[k * H + i], h2[i], out[k]);
    for (int k = 0; k < 3; k++) logit[k] = value[1 + k] + (out[k] + f->b3[k]);
}

/* A sample with sigma > 0: its interpolated row, where it is, and its colour's logits. */
typedef struct {
    vrow row;
    int64_t ray, sample;
    float sigma, logit[3];
} Hit;

/* Samples start..start + BLOCK - 1 of ray r: their hits appended to hits[*m], their evaluated
 * samples added to evaluated[r]. Cells first, then every lookup, then the densities, so that
 * the lookups' cache misses overlap (a lookup is eight independent loads). */
static void find_hits(const GridField *f, int64_t r, int64_t start, int64_t n_pts, const float *origins,
                      const float *directions, const float *depths, Hit *hits, int64_t *m, int64_t *evaluated) {
    int n = n_pts - start < BLOCK ? (int)(n_pts - start) : BLOCK, kept = 0;
    Cell cells[BLOCK];
    int64_t samples[BLOCK];
    for (int s = 0; s < n; s++) {
        float p[3];
        point_on_ray(origins + 3 * r, directions + 3 * r, depths[n_pts * r + start + s], p);
        Cell cell = cell_of(f, p);
        if (cell.evaluated) cells[kept] = cell, samples[kept++] = start + s;
    }
    evaluated[r] += kept;
    vrow rows[BLOCK];
    for (int s = 0; s < kept; s++) rows[s] = interpolate(f, &cells[s]);
    for (int s = 0; s < kept; s++) {
        float sigma = f->density_scale * softplus(rows[s][0] + f->density_shift);
        if (!cells[s].inside || sigma < f->min_sigma) continue;  /* sigma exactly 0 */
        Hit *hit = hits + (*m)++;
        hit->row = rows[s], hit->ray = r, hit->sample = samples[s], hit->sigma = sigma;
    }
}

/* The colour MLP's logits of hits[start..start + BLOCK - 1] (those below m). */
static void colour_hits(const GridField *f, Hit *hits, int64_t start, int64_t m, const float *ray_terms) {
    int n = m - start < BLOCK ? (int)(m - start) : BLOCK;
    vfloat value[ROW], logit[3];
    int64_t lane_ray[BLOCK];
    for (int s = 0; s < BLOCK; s++) lane_ray[s] = hits[start + (s < n ? s : n - 1)].ray;  /* spare lanes: the last */
    for (int c = 0; c <= f->n_features; c++)
        for (int s = 0; s < BLOCK; s++) value[c][s] = s < n ? hits[start + s].row[c] : 0.0f;
    colour_block(f, value, lane_ray, ray_terms, logit);
    for (int s = 0; s < n; s++)
        for (int k = 0; k < 3; k++) hits[start + s].logit[k] = logit[k][s];
}

/* Colours (n_rays, 3) of rays first..first + n_rays - 1 from their hits (m,): the samples
 * without one add nothing (alpha 0; (1 - 0) + 1e-10 rounds to 1 in float32). */
static void composite(const Hit *hits, int64_t m, int64_t first, int64_t n_rays, int64_t n_pts, const float *depths,
                      const float *norms, int white_background, float *colours) {
    const Hit *hit = hits, *end = hits + m;
    for (int64_t r = first; r < first + n_rays; r++) {
        const float *depth = depths + n_pts * r;
        float transmittance = 1.0f, weight_sum = 0.0f, colour[3] = {0.0f, 0.0f, 0.0f};
        for (; hit < end && hit->ray == r; hit++) {
            int64_t i = hit->sample;
            float delta = i + 1 < n_pts ? depth[i + 1] - depth[i] : 1e10f;
            float alpha = 1.0f - expf(-hit->sigma * delta * norms[r]);
            float weight = alpha * transmittance;
            for (int k = 0; k < 3; k++) colour[k] += weight * sigmoid(hit->logit[k]);
            weight_sum += weight;
            transmittance *= (1.0f - alpha) + 1e-10f;
        }
        for (int k = 0; k < 3; k++) colours[3 * r + k] = white_background ? colour[k] + (1.0f - weight_sum) : colour[k];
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
    /* Rays go in groups of about GROUP_SAMPLES samples: every hit of a group is found, then
     * coloured (BLOCK hits to a vector, whichever rays they lie on), then composited. Colouring
     * while the next group is found was no faster (BENCHMARKS.md, "A paper-setting trial per scene"). */
    int64_t group = n_pts >= GROUP_SAMPLES ? 1 : GROUP_SAMPLES / n_pts, blocks = (n_pts + BLOCK - 1) / BLOCK;
    Hit *hits = aligned_alloc(_Alignof(Hit), sizeof(Hit) * group * n_pts);
    if (!hits) return -2;
    for (int64_t r = 0; r < n_rays; r++) evaluated[r] = 0;
    for (int64_t first = 0; first < n_rays; first += group) {
        int64_t rays = n_rays - first < group ? n_rays - first : group, m = 0;
        for (int64_t r = first; r < first + rays; r++)
            for (int64_t b = 0; b < blocks; b++)
                find_hits(f, r, b * BLOCK, n_pts, origins, directions, depths, hits, &m, evaluated);
        for (int64_t start = 0; start < m; start += BLOCK) colour_hits(f, hits, start, m, ray_terms);
        composite(hits, m, first, rays, n_pts, depths, norms, white_background, colours);
    }
    free(hits);
    return 0;
}
