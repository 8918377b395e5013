/* C fast path of zltorch.arena.RaycastArena (docs/arena.md, "Fast path").
 *
 * Sensor energies / bits (5 cones x n_rays rays x the candidate segments of the agent's cell,
 * nearest hit per ray, E = scale * sum dtheta / h), the exact swept collision checks of the three
 * actions (outcomes) and the move itself (new pose, distance, n_forward, n_moves, sensors at the
 * new pose), for B agents, one agent after the other (each agent's work is small).
 *
 * Semantics: operation for operation the torch code of zltorch/arena/raycast.py, in the arena's
 * dtype (float32 or float64; this file is compiled twice through a self-include, see the bottom),
 * with IEEE arithmetic (the loader compiles with -ffp-contract=off and without -ffast-math, so no
 * fused multiply-add and no reassociation).  Python scalars of the torch code are rounded to the
 * dtype exactly as torch does (e.g. (float)reach).  Two differences, both at the level of float
 * rounding:
 *   - sin / cos: float64 uses libm, float32 the double-precision value rounded to float32 (see
 *     ray_dirs); both are correctly rounded in practice, while torch uses its own vector routines
 *     (MKL VML), which differ from them by one ulp on ~5% of float32 arguments (~0.2% in float64);
 *   - the ray contributions of a cone are summed left to right (torch's reduction order may
 *     differ).
 * Candidate segments are culled before the exact tests when they cannot meet the shape (a cone:
 * outside the reach disc, or wholly behind the sensor or beyond one edge of the cone; the swept
 * rectangle; the disc swept by a turn) by more than a 0.1 cm margin, far beyond rounding, so the
 * exact tests could not pass there and no result changes.  The cell table's padding rows (1e4 cm
 * outside the arena) are dropped.
 *
 * Several layouts (zltorch.arena.multi): the candidate table holds n_layouts blocks of
 * n_cells^2 cells, and each call takes layout (B,), agent b's block (NULL: one layout, block 0,
 * the single-layout path unchanged).
 *
 * Exported: arena_abi_version(), arena_geom_size(), arena_{sense,outcomes,step}_{f32,f64}.
 */
#ifndef ARENA_BODY

#include <math.h>
#include <stdint.h>
#include <string.h>

#define ARENA_ABI_VERSION 2
#define ARENA_MAX_CAND 256 /* candidate segments of one cell (the loader checks) */
#define ARENA_MAX_RAYS 248 /* rays per cone (the loader checks; arrays are padded to 8) */

/* Geometry constants, all as Python floats (double); mirrored by _Geom in arena_kernel.py. */
typedef struct {
    int64_t n_cells;      /* cells per side of the candidate table */
    int64_t n_rays;       /* rays per cone */
    const void *angles;   /* (5, n_rays) ray angles relative to the heading, arena dtype */
    const int64_t *cell_off; /* (n_cells^2 + 1) CSR offsets into segs */
    const void *segs;     /* (nnz, 5) ax, ay, dx, dy, 1/len per candidate, arena dtype */
    double cell_size, reach, threshold, energy_scale, ray_width;
    double half;          /* robot_size / 2 */
    double step;          /* step_length */
    double half_step;     /* 0.5 * step_length */
    double radius;        /* turning_radius */
    double turn;          /* turn angle, rad */
    double cos_turn, sin_turn, two_pi;
    double trav_fwd, trav_turn; /* distance increments, already rounded to float32 as torch.where does */
    double sp[5][2];      /* sensor positions (forward, left), cm */
    double cull_sense, cull_rect_start, cull_rect_fwd, cull_turn; /* culling radii incl. margin */
    const double *cos_ang, *sin_ang; /* (5, n_rays) cos / sin of the ray angles, double */
    double cone_cs[5][4]; /* per cone: cos, sin of the facing angle; cos, sin of half the cone */
    double cull_margin;
} arena_geom;

int64_t arena_abi_version(void) { return ARENA_ABI_VERSION; }
int64_t arena_geom_size(void) { return (int64_t)sizeof(arena_geom); }
int64_t arena_max_candidates(void) { return ARENA_MAX_CAND; }
int64_t arena_max_rays(void) { return ARENA_MAX_RAYS; }

/* whether the segment a + u d, u in [0, 1], comes within radius of (px, py); double, no division */
static inline int seg_within(double px, double py, double ax, double ay, double dx, double dy,
                             double radius) {
    const double wx = px - ax, wy = py - ay;
    const double ww = wx * wx + wy * wy, r2 = radius * radius;
    if (ww <= r2) return 1;                       /* the start point is within reach */
    const double proj = wx * dx + wy * dy, dd = dx * dx + dy * dy;
    if (proj <= 0) return 0;                      /* nearest point: the start point */
    if (proj >= dd) {                             /* nearest point: the end point */
        const double ex = wx - dx, ey = wy - dy;
        return ex * ex + ey * ey <= r2;
    }
    return ww * dd - proj * proj <= r2 * dd;      /* perpendicular distance^2 * dd */
}

/* Keep only the candidates idx[0..n) that can meet the cone: the part of the segment inside the
 * reach disc (radius rr) must not lie wholly behind the sensor or wholly beyond one of the cone's
 * two edge lines, by more than margin (cm).  Rays point within the cone, so no ray can hit a
 * dropped segment.  o: sensor; (co, so): cos / sin of the heading; cs: cos / sin of the facing
 * angle relative to the heading and of the half cone angle.  Double precision. */
static int cone_cull(const void *segv, int f32, int *idx, int n, double ox, double oy, double co,
                     double so, const double cs[4], double rr, double margin) {
    const double fx = co * cs[0] - so * cs[1], fy = so * cs[0] + co * cs[1]; /* facing */
    const double lx = fx * cs[2] - fy * cs[3], ly = fy * cs[2] + fx * cs[3]; /* left edge */
    const double rx = fx * cs[2] + fy * cs[3], ry = fy * cs[2] - fx * cs[3]; /* right edge */
    int m = 0;
    for (int i = 0; i < n; i++) {
        double sg[4];
        for (int q = 0; q < 4; q++)
            sg[q] = f32 ? (double)((const float *)segv)[5 * idx[i] + q]
                        : ((const double *)segv)[5 * idx[i] + q];
        const double wx = sg[0] - ox, wy = sg[1] - oy, dx = sg[2], dy = sg[3];
        const double dd = dx * dx + dy * dy, wd = wx * dx + wy * dy;
        const double disc = wd * wd - dd * (wx * wx + wy * wy - rr * rr);
        if (!(disc >= 0) || !(dd > 0)) { idx[m++] = idx[i]; continue; } /* keep: exact tests decide */
        const double sq = sqrt(disc);
        double u0 = (-wd - sq) / dd, u1 = (-wd + sq) / dd;
        if (u0 < 0) u0 = 0;
        if (u1 > 1) u1 = 1;
        if (u0 > u1) { idx[m++] = idx[i]; continue; }
        const double p0x = wx + u0 * dx, p0y = wy + u0 * dy, p1x = wx + u1 * dx, p1y = wy + u1 * dy;
        const int behind = p0x * fx + p0y * fy < -margin && p1x * fx + p1y * fy < -margin;
        const int left = lx * p0y - ly * p0x > margin && lx * p1y - ly * p1x > margin;
        const int right = rx * p0y - ry * p0x < -margin && rx * p1y - ry * p1x < -margin;
        if (!(behind || left || right)) idx[m++] = idx[i];
    }
    return m;
}

/* torch: clamp((x / cell).long(), 0, n - 1); x86 converts NaN / out-of-range to INT64_MIN -> 0 */
static inline int64_t cell_coord(double q, int64_t n) {
    if (!(q > -9.2e18 && q < 9.2e18)) return 0;
    int64_t i = (int64_t)q;
    return i < 0 ? 0 : (i > n - 1 ? n - 1 : i);
}

#define ARENA_BODY
#define REAL float
#define ARENA_IS_F32 1
#define SFX(name) name##_f32
#define SIN sinf
#define COS cosf
#define FMOD fmodf
#define FABS fabsf
#define SQRT sqrtf
#include "arena.c" /* this file again, with ARENA_BODY defined */
#undef REAL
#undef SFX
#undef SIN
#undef COS
#undef FMOD
#undef FABS
#undef SQRT
#undef ARENA_IS_F32
#define REAL double
#define ARENA_IS_F32 0
#define SFX(name) name##_f64
#define SIN sin
#define COS cos
#define FMOD fmod
#define FABS fabs
#define SQRT sqrt
#include "arena.c" /* this file again, with ARENA_BODY defined */

#else /* ARENA_BODY: the dtype-generic part, REAL = float or double */

/* The candidate segments of the cell of (x, y) in layout block lay: rows [lo, hi) of g->segs. */
static inline void SFX(cell_range)(const arena_geom *g, int64_t lay, REAL x, REAL y, int64_t *lo,
                                   int64_t *hi) {
    const int64_t n = g->n_cells;
    const REAL cs = (REAL)g->cell_size;
    int64_t ix = cell_coord((double)(x / cs), n);
    int64_t iy = cell_coord((double)(y / cs), n);
    int64_t c = lay * n * n + iy * n + ix;
    *lo = g->cell_off[c];
    *hi = g->cell_off[c + 1];
}

/* Indices (relative to lo) of the candidates within radius of (px, py). */
static inline int SFX(near)(const REAL *seg, int64_t lo, int64_t hi, double px, double py,
                            double radius, int *idx) {
    int n = 0;
    for (int64_t j = lo; j < hi; j++) {
        const REAL *sj = seg + 5 * j;
        if (seg_within(px, py, sj[0], sj[1], sj[2], sj[3], radius)) idx[n++] = (int)j;
    }
    return n;
}

/* Ray directions ux = cos(a), uy = sin(a), a = th + ang[r] (rounded to REAL as torch does),
 * for the n rays of one cone.  float64: libm.  float32: the double-precision values of cos / sin
 * at the float32 angle a (angle addition from cos th, sin th and the tabulated cos / sin of the
 * offsets, corrected by the exact rounding error e = a - (th + ang[r]) of the float32 sum),
 * rounded to float32: correctly rounded except within ~1e-16 of a rounding boundary, like libm's
 * cosf / sinf, and ~10x cheaper.  co / so: (double) cos th, sin th; ca / sa: cos / sin of ang. */
static inline void SFX(ray_dirs)(REAL th, double co, double so, const REAL *ang, const double *ca,
                                 const double *sa, int64_t n, REAL *ux, REAL *uy) {
#if ARENA_IS_F32
    for (int64_t r = 0; r < n; r++) {
        const REAL a = th + ang[r];
        const double e = (double)a - ((double)th + (double)ang[r]);
        const double cx = co * ca[r] - so * sa[r], sx = so * ca[r] + co * sa[r];
        const double hh = 0.5 * e * e;
        ux[r] = (REAL)(cx - e * sx - hh * cx);
        uy[r] = (REAL)(sx + e * cx - hh * sx);
    }
#else
    (void)co; (void)so; (void)ca; (void)sa;
    for (int64_t r = 0; r < n; r++) {
        const REAL a = th + ang[r];
        ux[r] = COS(a);
        uy[r] = SIN(a);
    }
#endif
}

/* (5,) energies of one agent at (x, y, th), c = cos th, s = sin th: RaycastArena._energy_torch.
 * Loop: cone, candidate segment (in table order), ray; per ray the first nearest hit wins, as
 * torch's min over the segment axis (strict <). */
static void SFX(energy_one)(const arena_geom *g, int64_t lay, REAL x, REAL y, REAL th, REAL c,
                            REAL s, REAL *energy) {
    const REAL *seg = (const REAL *)g->segs;
    const REAL *ang = (const REAL *)g->angles;
    const int64_t R = g->n_rays, RP = (R + 7) & ~(int64_t)7;
    const REAL reach = (REAL)g->reach, rw = (REAL)g->ray_width, scale = (REAL)g->energy_scale;
    int64_t lo, hi;
    SFX(cell_range)(g, lay, x, y, &lo, &hi);
    int idx[ARENA_MAX_CAND];
    REAL ux[ARENA_MAX_RAYS + 8], uy[ARENA_MAX_RAYS + 8], best[ARENA_MAX_RAYS + 8], besth[ARENA_MAX_RAYS + 8];
    double co = 0, so = 0;
    int have_trig = 0;
    for (int k = 0; k < 5; k++) {
        const REAL pf = (REAL)g->sp[k][0], pl = (REAL)g->sp[k][1];
        const REAL ox = x + pf * c - pl * s;
        const REAL oy = y + pf * s + pl * c;
        int n = SFX(near)(seg, lo, hi, ox, oy, g->cull_sense, idx);
        if (n == 0) { energy[k] = scale * (REAL)0; continue; }
        if (!have_trig) { co = cos((double)th); so = sin((double)th); have_trig = 1; }
        n = cone_cull(seg, sizeof(REAL) == 4, idx, n, ox, oy, co, so, g->cone_cs[k], g->cull_sense,
                      g->cull_margin);
        if (n == 0) { energy[k] = scale * (REAL)0; continue; }
        SFX(ray_dirs)(th, co, so, ang + k * R, g->cos_ang + k * R, g->sin_ang + k * R, R, ux, uy);
        /* padding rays (u = 0: denom = 0, t = inf or nan) never hit; whole vectors, no epilogue */
        for (int64_t r = R; r < RP; r++) { ux[r] = 0; uy[r] = 0; }
        for (int64_t r = 0; r < RP; r++) { best[r] = (REAL)INFINITY; besth[r] = 0; }
        for (int m = 0; m < n; m++) {
            const REAL *sj = seg + 5 * idx[m];
            const REAL dx = sj[2], dy = sj[3];
            const REAL wx = sj[0] - ox, wy = sj[1] - oy;
            const REAL numt = wx * dy - wy * dx;
            const REAL hline = FABS(numt) * sj[4];
            for (int64_t r = 0; r < RP; r++) {
                const REAL denom = ux[r] * dy - uy[r] * dx;
                const REAL nums = wx * uy[r] - wy * ux[r];
                const REAL t = numt / denom;
                const REAL sp = nums / denom;
                const int take = t > 0 && t <= reach && sp >= 0 && sp <= 1 && t < best[r];
                best[r] = take ? t : best[r];
                besth[r] = take ? hline : besth[r];
            }
        }
        REAL total = 0;
        for (int64_t r = 0; r < R; r++) total += (best[r] < (REAL)INFINITY) ? rw / besth[r] : (REAL)0;
        energy[k] = scale * total;
    }
}

/* RaycastArena._rect_hits for one agent over the candidates idx[0..n) */
static int SFX(rect_hits)(const REAL *seg, const int *idx, int n, REAL cx, REAL cy, REAL c,
                          REAL s, REAL hf, REAL hlat) {
    for (int m = 0; m < n; m++) {
        const REAL *sj = seg + 5 * idx[m];
        const REAL ax = sj[0], ay = sj[1], dx = sj[2], dy = sj[3], inv = sj[4];
        const REAL rx = ax - cx, ry = ay - cy;
        const REAL f1 = rx * c + ry * s, l1 = -rx * s + ry * c;
        const REAL f2 = f1 + dx * c + dy * s, l2 = l1 - dx * s + dy * c;
        const REAL fmx = f1 > f2 ? f1 : f2, fmn = f1 < f2 ? f1 : f2;
        const REAL lmx = l1 > l2 ? l1 : l2, lmn = l1 < l2 ? l1 : l2;
        if (!(fmx >= -hf && fmn <= hf && lmx >= -hlat && lmn <= hlat)) continue;
        const REAL nx = -dy * inv, ny = dx * inv;
        if (FABS(rx * nx + ry * ny) <= hf * FABS(nx * c + ny * s) + hlat * FABS(-nx * s + ny * c))
            return 1;
    }
    return 0;
}

/* RaycastArena._arc_hits: does the arc about (px, py) from v to e (turning with sign) meet the
 * segment a + u d, u in [0, 1]? */
static inline int SFX(arc_hit)(REAL px, REAL py, REAL vx, REAL vy, REAL ex, REAL ey, REAL sign,
                               REAL ax, REAL ay, REAL dx, REAL dy) {
    const REAL wx = ax - px, wy = ay - py;
    const REAL a = dx * dx + dy * dy;
    const REAL b = dx * wx + dy * wy;
    const REAL cq = wx * wx + wy * wy - (vx * vx + vy * vy);
    const REAL disc = b * b - a * cq;
    if (!(disc >= 0)) return 0;
    const REAL sq = SQRT(disc); /* torch: sqrt(clamp(disc, min=0)); disc >= 0 here */
    const REAL roots[2] = {(-b - sq) / a, (-b + sq) / a};
    for (int i = 0; i < 2; i++) {
        const REAL root = roots[i];
        if (!(root >= 0 && root <= 1)) continue;
        const REAL qx = wx + root * dx, qy = wy + root * dy;
        if (sign * (vx * qy - vy * qx) >= 0 && sign * (qx * ey - qy * ex) >= 0) return 1;
    }
    return 0;
}

/* RaycastArena._outcomes_torch for one agent: out[0..3) forward / left / right */
static void SFX(outcomes_one)(const arena_geom *g, int64_t lay, REAL x, REAL y, REAL c, REAL s,
                              uint8_t *out) {
    const REAL *seg = (const REAL *)g->segs;
    const REAL h = (REAL)g->half, hs = (REAL)g->half_step;
    int64_t lo, hi;
    SFX(cell_range)(g, lay, x, y, &lo, &hi);
    int idx[ARENA_MAX_CAND];
    int n = SFX(near)(seg, lo, hi, x, y, g->cull_rect_start, idx);
    const int start = SFX(rect_hits)(seg, idx, n, x, y, c, s, h, h);
    if (start) { out[0] = out[1] = out[2] = 1; return; }
    const REAL fx = x + hs * c, fy = y + hs * s;
    n = SFX(near)(seg, lo, hi, fx, fy, g->cull_rect_fwd, idx);
    out[0] = (uint8_t)SFX(rect_hits)(seg, idx, n, fx, fy, c, s, (REAL)(g->half + g->half_step), h);
    /* corners: front-left, front-right, rear-right, rear-left */
    static const double F[4] = {1.0, 1.0, -1.0, -1.0}, L[4] = {1.0, -1.0, -1.0, 1.0};
    REAL cx[4], cy[4];
    for (int i = 0; i < 4; i++) {
        const REAL f = (REAL)F[i] * h, l = (REAL)L[i] * h;
        cx[i] = x + f * c - l * s;
        cy[i] = y + f * s + l * c;
    }
    const REAL cosd = (REAL)g->cos_turn, sind = (REAL)g->sin_turn, r = (REAL)g->radius;
    for (int turn = 0; turn < 2; turn++) {
        const REAL sg = turn == 0 ? (REAL)1 : (REAL)-1;
        const REAL sr = sg * r;
        const REAL px = x - sr * s, py = y + sr * c;
        int hit = 0;
        n = SFX(near)(seg, lo, hi, px, py, g->cull_turn, idx);
        /* corner arcs against the segments */
        for (int i = 0; i < 4 && !hit; i++) {
            const REAL vx = cx[i] - px, vy = cy[i] - py;
            const REAL ex = vx * cosd - sg * vy * sind, ey = sg * vx * sind + vy * cosd;
            for (int m = 0; m < n && !hit; m++) {
                const REAL *sj = seg + 5 * idx[m];
                hit = SFX(arc_hit)(px, py, vx, vy, ex, ey, sg, sj[0], sj[1], sj[2], sj[3]);
            }
        }
        /* segment end points, rotating the other way in the robot's frame, against the edges */
        for (int m = 0; m < n && !hit; m++) {
            const REAL *sj = seg + 5 * idx[m];
            for (int e = 0; e < 2 && !hit; e++) {
                const REAL qx = e == 0 ? sj[0] : sj[0] + sj[2];
                const REAL qy = e == 0 ? sj[1] : sj[1] + sj[3];
                const REAL wx = qx - px, wy = qy - py;
                const REAL vfx = wx * cosd + sg * wy * sind, vfy = -sg * wx * sind + wy * cosd;
                for (int i = 0; i < 4 && !hit; i++) {
                    const int j = (i + 1) & 3;
                    hit = SFX(arc_hit)(px, py, wx, wy, vfx, vfy, -sg, cx[i], cy[i],
                                       cx[j] - cx[i], cy[j] - cy[i]);
                }
            }
        }
        out[1 + turn] = (uint8_t)hit;
    }
}

static inline REAL SFX(remainder)(REAL a, REAL b) {
    REAL m = FMOD(a, b);
    if (m != 0 && ((b < 0) != (m < 0))) m += b;
    return m;
}

/* energies (B, 5) and / or bits (B, 5) at the given poses; either output may be NULL */
int64_t SFX(arena_sense)(const arena_geom *g, int64_t B, const int64_t *layout, const REAL *x,
                         const REAL *y, const REAL *th, REAL *energy, uint8_t *bits) {
    const REAL thr = (REAL)g->threshold;
    for (int64_t b = 0; b < B; b++) {
        REAL e[5];
        SFX(energy_one)(g, layout ? layout[b] : 0, x[b], y[b], th[b], COS(th[b]), SIN(th[b]), e);
        for (int k = 0; k < 5; k++) {
            if (energy) energy[5 * b + k] = e[k];
            if (bits) bits[5 * b + k] = e[k] > thr;
        }
    }
    return 0;
}

/* (B, 3) collision flags of forward / left / right */
int64_t SFX(arena_outcomes)(const arena_geom *g, int64_t B, const int64_t *layout, const REAL *x,
                            const REAL *y, const REAL *th, uint8_t *out) {
    for (int64_t b = 0; b < B; b++)
        SFX(outcomes_one)(g, layout ? layout[b] : 0, x[b], y[b], COS(th[b]), SIN(th[b]),
                          out + 3 * b);
    return 0;
}

/* One move of B agents (RaycastArena._step_torch).  Returns -1, or the index of the first action
 * not in {0, 1, 2} (then nothing is written).  outcomes_in (B, 3) may be NULL (computed here). */
int64_t SFX(arena_step)(const arena_geom *g, int64_t B, const int64_t *layout, const REAL *x,
                        const REAL *y, const REAL *th, const REAL *dist, const int64_t *nfwd, const int64_t *nmov,
                        const int64_t *actions, const uint8_t *outcomes_in, REAL *ox, REAL *oy,
                        REAL *oth, REAL *odist, int64_t *onfwd, int64_t *onmov, uint8_t *collided,
                        uint8_t *bits) {
    for (int64_t b = 0; b < B; b++)
        if (actions[b] < 0 || actions[b] > 2) return b;
    const REAL st = (REAL)g->step, r = (REAL)g->radius, d = (REAL)g->turn;
    const REAL two_pi = (REAL)g->two_pi, thr = (REAL)g->threshold;
    const REAL trav[3] = {(REAL)g->trav_fwd, (REAL)g->trav_turn, (REAL)g->trav_turn};
    for (int64_t b = 0; b < B; b++) {
        const REAL xb = x[b], yb = y[b], tb = th[b];
        const int64_t lay = layout ? layout[b] : 0;
        const REAL c = COS(tb), s = SIN(tb);
        const int64_t a = actions[b];
        int col;
        if (outcomes_in) {
            col = outcomes_in[3 * b + a] != 0;
        } else {
            uint8_t o[3];
            SFX(outcomes_one)(g, lay, xb, yb, c, s, o);
            col = o[a];
        }
        REAL nx = xb, ny = yb, nt = tb;
        if (!col) {
            if (a == 0) {
                nx = xb + st * c;
                ny = yb + st * s;
            } else if (a == 1) {
                const REAL t1 = tb + d;
                nx = xb + r * (-s + SIN(t1));
                ny = yb + r * (c - COS(t1));
                nt = SFX(remainder)(t1, two_pi);
            } else {
                const REAL t2 = tb - d;
                nx = xb - r * (-s + SIN(t2));
                ny = yb - r * (c - COS(t2));
                nt = SFX(remainder)(t2, two_pi);
            }
        }
        ox[b] = nx;
        oy[b] = ny;
        oth[b] = nt;
        odist[b] = dist[b] + (col ? (REAL)0 : trav[a]);
        onfwd[b] = nfwd[b] + (!col && a == 0);
        onmov[b] = nmov[b] + 1;
        collided[b] = (uint8_t)col;
        REAL e[5];
        const REAL c2 = col || a == 0 ? c : COS(nt), s2 = col || a == 0 ? s : SIN(nt);
        SFX(energy_one)(g, lay, nx, ny, nt, c2, s2, e);
        for (int k = 0; k < 5; k++) bits[5 * b + k] = e[k] > thr;
    }
    return -1;
}

#endif /* ARENA_BODY */
