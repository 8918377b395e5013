/* Vector helpers of the compiled kernels, included once per element type and width: with ZT /
 * ZI the element and its integer type (float / int32_t or double / int64_t), ZSUF the suffix of
 * the names it defines (zv_<ZSUF>, zsel_<ZSUF>, zexp_<ZSUF>, ...), ZL_VEC_BYTES the bytes of one
 * vector and ZL_IS_DOUBLE.  zl_move_body.h includes it for its float32 and float64 groups,
 * zl_move.c once more for the float64 groups of the choice likelihood (zl_fit_body.h).  The
 * includer #undefs the macros it defines (SEL, SELI, LD, LDI, ST, ZV, ZM, ZW, ZLF, ZL_CAT,
 * ZL_CAT2).
 */

#define ZL_CAT2(a, b) a##_##b
#define ZL_CAT(a, b) ZL_CAT2(a, b)
#define ZLF(name) ZL_CAT(name, ZSUF)

#define ZW ((int)(ZL_VEC_BYTES / sizeof(ZT)))
#define ZV ZLF(zv)
#define ZM ZLF(zm)
typedef ZT ZV __attribute__((vector_size(ZL_VEC_BYTES)));
typedef ZI ZM __attribute__((vector_size(ZL_VEC_BYTES)));

/* lane-wise select: m ? a : b (m is -1 / 0 per lane) */
static inline __attribute__((always_inline)) ZV ZLF(zsel)(ZM m, ZV a, ZV b)
{
    return (ZV)(((ZM)a & m) | ((ZM)b & ~m));
}
static inline __attribute__((always_inline)) ZM ZLF(zseli)(ZM m, ZM a, ZM b)
{
    return (a & m) | (b & ~m);
}
#define SEL ZLF(zsel)
#define SELI ZLF(zseli)

/* exp(x) on a vector, without libm (Cephes-style: Cody-Waite range reduction, polynomial or
 * rational approximation, exponent built from bits); about 1 ulp.  Overflow gives +inf,
 * underflow 0, NaN stays NaN. */
static inline __attribute__((always_inline)) ZV ZLF(zexp)(ZV x)
{
#if ZL_IS_DOUBLE
    typedef uint64_t ZU __attribute__((vector_size(ZL_VEC_BYTES)));
    const double hi = 709.0, lo = -708.0;
    const ZV vhi = (ZV){0} + hi, vlo = (ZV){0} + lo;
    ZV xc = SEL(x > hi, vhi, x);
    xc = SEL(xc < lo, vlo, xc);
    const double magic = 6755399441055744.0; /* 1.5 * 2^52: round to nearest */
    ZV t = xc * 1.4426950408889634073599 + magic;
    ZV n = t - magic;
    ZU ebits = ((ZU)t + (uint64_t)1023) << 52; /* 2^n */
    ZV scale = (ZV)ebits;
    ZV r = xc - n * 6.93145751953125E-1;
    r = r - n * 1.42860682030941723212E-6;
    ZV rr = r * r;
    ZV px = r * ((1.26177193074810590878E-4 * rr + 3.02994407707441961300E-2) * rr
                 + 9.99999999999999999910E-1);
    ZV qx = ((3.00198505138664455042E-6 * rr + 2.52448340349684104192E-3) * rr
             + 2.27265548208155028766E-1) * rr + 2.00000000000000000009E0;
    ZV e = px / (qx - px);
    e = 1.0 + 2.0 * e;
    ZV res = e * scale;
    const ZV inf = (ZV){0} + (double)INFINITY, zero = (ZV){0};
#else
    typedef uint32_t ZU __attribute__((vector_size(ZL_VEC_BYTES)));
    const float hi = 88.3f, lo = -87.3f;
    const ZV vhi = (ZV){0} + hi, vlo = (ZV){0} + lo;
    ZV xc = SEL(x > hi, vhi, x);
    xc = SEL(xc < lo, vlo, xc);
    const float magic = 12582912.0f; /* 1.5 * 2^23 */
    ZV t = xc * 1.44269504088896341f + magic;
    ZV n = t - magic;
    ZU ebits = ((ZU)t + (uint32_t)127) << 23;
    ZV scale = (ZV)ebits;
    ZV r = xc - n * 0.693359375f;
    r = r - n * -2.12194440e-4f;
    ZV rr = r * r;
    ZV y = ((((1.9875691500E-4f * r + 1.3981999507E-3f) * r + 8.3334519073E-3f) * r
             + 4.1665795894E-2f) * r + 1.6666665459E-1f) * r + 5.0000001201E-1f;
    y = y * rr + r;
    y = y + 1.0f;
    ZV res = y * scale;
    const ZV inf = (ZV){0} + INFINITY, zero = (ZV){0};
#endif
    res = SEL(x > hi, inf, res);
    res = SEL(x < lo, zero, res);
    return SEL(x != x, x, res);
}

/* Gather / scatter of the lanes of a group of nb <= ZW agents (lanes past nb repeat lane 0 on
 * load and are dropped on store). */
static inline __attribute__((always_inline)) ZV ZLF(zld)(const ZT *base, int64_t stride, int nb)
{
    ZV v;
    if (nb == ZW && stride == 1) { /* a full group of consecutive values: one vector load */
        memcpy(&v, base, sizeof v);
        return v;
    }
    ZT tmp[ZW];
    if (nb == ZW)
        for (int l = 0; l < ZW; l++) tmp[l] = base[l * stride];
    else
        for (int l = 0; l < ZW; l++) tmp[l] = base[(l < nb ? l : 0) * stride];
    memcpy(&v, tmp, sizeof v);
    return v;
}
static inline __attribute__((always_inline)) ZM ZLF(zldi)(const int64_t *base, int64_t stride,
                                                          int nb)
{
    ZM v;
    if (nb == ZW && stride == 1) { /* full group: load ZW int64 and narrow them in vectors */
        typedef int64_t ZL64 __attribute__((vector_size(ZW * 8)));
        ZL64 wide;
        memcpy(&wide, base, sizeof wide);
        return __builtin_convertvector(wide, ZM);
    }
    ZI tmp[ZW];
    for (int l = 0; l < ZW; l++) tmp[l] = (ZI)base[(l < nb ? l : 0) * stride];
    memcpy(&v, tmp, sizeof v);
    return v;
}
static inline __attribute__((always_inline)) ZM ZLF(zldb)(const uint8_t *base, int64_t stride,
                                                          int nb)
{
    ZI tmp[ZW];
    for (int l = 0; l < ZW; l++) tmp[l] = base[(l < nb ? l : 0) * stride] ? (ZI)-1 : (ZI)0;
    ZM v;
    memcpy(&v, tmp, sizeof v);
    return v;
}
static inline __attribute__((always_inline)) void ZLF(zst)(ZT *base, int64_t stride, int nb,
                                                           ZV v, const uint8_t *act)
{
    ZT tmp[ZW];
    memcpy(tmp, &v, sizeof v);
    if (act) {
        for (int l = 0; l < nb; l++)
            if (act[l]) base[l * stride] = tmp[l];
    } else {
        for (int l = 0; l < nb; l++) base[l * stride] = tmp[l];
    }
}
static inline __attribute__((always_inline)) void ZLF(zsti)(int64_t *base, int nb, ZM v,
                                                            const uint8_t *act)
{
    ZI tmp[ZW];
    memcpy(tmp, &v, sizeof v);
    if (act) {
        for (int l = 0; l < nb; l++)
            if (act[l]) base[l] = (int64_t)tmp[l];
    } else {
        for (int l = 0; l < nb; l++) base[l] = (int64_t)tmp[l];
    }
}
#define LD ZLF(zld)
#define LDI ZLF(zldi)
#define ST ZLF(zst)
