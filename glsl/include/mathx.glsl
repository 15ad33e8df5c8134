// Elementary functions the kernel needs with known accuracy: log2 and exp2 by range reduction and a
// polynomial, in f32 and (because GLSL has none) in f64, plus a cancellation-free x^alpha for x = 1 - t.
//
// None of these contain control flow: lavapipe turns any branch around the light code into per-lane
// gathers of the light data (see docs/design.md), so every choice below is a select.

// exp2 results below 2^-60 are returned as exactly 0 (2^-125 where some light is bright, BRIGHT), so
// that every result is a normal f32 and att x power stays one (denormals cost ~100 cycles an operation
// on x86). With BRIGHT the caller flushes further, relative to the light's brightness (phong.glsl,
// power_min).
#define EXP2_FLUSH (BRIGHT ? -125.0 : -60.0)

// ---------------------------------------------------------------------------------------------- f32

// 2^y for y <= 0 (larger y is not needed: x^alpha with x <= 1). Relative error ~2 ulp for y >= -125;
// results are >= 2^-125.5 (normal) or 0 (EXP2_FLUSH).
float exp2_f32(float y) {
    float yc = max(y, EXP2_FLUSH);
    float n = floor(yc + 0.5);
    float f = yc - n; // [-0.5, 0.5]
    // Near-minimax fit of 2^f on [-0.5, 0.5], relative error 1.9e-9 before rounding.
    float p = fma(f, 1.5345807515676488e-4, 1.3399931183526e-3);
    p = fma(f, p, 9.618488973810364e-3);
    p = fma(f, p, 5.5503287770765394e-2);
    p = fma(f, p, 2.4022646890479635e-1);
    p = fma(f, p, 6.931472057371982e-1);
    p = fma(f, p, 1.0000000005541874);
    float r = intBitsToFloat(floatBitsToInt(p) + (int(n) << 23));
    return y < EXP2_FLUSH ? 0.0 : r;
}

// log2(1 - t) for t in [0, 1), accurate to a few ulp of the result even when t is tiny: where
// 1 - t >= sqrt(1/2) the reduced argument is -t itself, so the rounding of 1 - t never enters.
float log2_1m_f32(float t) {
    float x = 1.0 - t;
    // x = 2^e * m with m in [sqrt(1/2), sqrt(2)).
    int bits = floatBitsToInt(x);
    int e = (bits - 0x3f3504f3) >> 23;
    float m = intBitsToFloat(bits - (e << 23));
    float f = e == 0 ? -t : m - 1.0; // exact: Sterbenz
    // ln(1 + f) = 2 atanh(u), u = f / (2 + f), |u| <= 0.1716.
    float u = f / (2.0 + f);
    float s = u * u;
    float q = fma(s, 1.0 / 9.0, 1.0 / 7.0);
    q = fma(s, q, 1.0 / 5.0);
    q = fma(s, q, 1.0 / 3.0);
    q = fma(s, q, 1.0);
    float ln_m = 2.0 * u * q;
    return fma(ln_m, 1.4426950408889634, float(e));
}

// (1 - t)^alpha for t in [0, 2], alpha >= 0, with 0^0 = 1. zero_pow is (alpha == 0 ? 1 : 0).
float pow_1m_f32(float t, float alpha, float zero_pow) {
    float tc = min(t, 0.99999994); // keeps log2 finite; t >= 1 is handled by the select below
    float p = exp2_f32(alpha * log2_1m_f32(tc));
    return t < 1.0 ? p : zero_pow;
}

#if !defined(PRECISION_F64)
// ------------------------------------------------------------------------------ integer exponents
// (1 - t)^e for an integer e in [0, 2^14) by repeated squaring. x = 1 - t is first carried as its
// complement, c_0 = min(t, 1) and c_{j+1} = c_j (2 - c_j) = 1 - (1 - c_j)^2 = 1 - x^(2^(j+1)), so 1 - t
// is never rounded on the way (near the highlight, where t is tiny, each squaring just doubles c,
// exactly). Each power y_j = x^(2^j) is taken from the complement, y_j = 1 - c_j, while c_j < 1/2:
// then y_j > 1/2 and its relative error is a few ulp. Once c_j >= 1/2 the complement no longer fixes
// y_j relative to its size, so y_j = y_{j-1}^2 continues in x itself, from a y_{j-1} that still had
// that relative accuracy: the error then grows by one rounding and a doubling per squaring, as
// |log2 y_j| does, so it stays relative to the result however small it gets (a few ulp times
// |log2 x^e|, like exp2(e log2 x)). x^e is the product of the y_j of e's set bits. e = 0 gives 1, also
// for x = 0; t >= 1 gives 0. The exponents are specialisation constants: every test of a bit folds
// away, and NIR drops the squarings and powers no exponent needs.

// x^e as the product of the powers y_j = x^(2^j) of e's set bits j. No product may be a denormal:
//   * without BRIGHT every y_j is >= 2^-60 or 0 (integer_power_1m), so every product is >= 2^-120 or
//     0, and one below 2^-60 is flushed: x^e is then >= 2^-60 or 0, as exp2_f32's results are.
//   * with BRIGHT (every y_j >= 2^-126 or 0): a factor is used only where the two factors' biased
//     exponents sum to at least 128, which makes the product >= 2^-126; else it is replaced by 0. A
//     product dropped so is below 2^-125 (one in [2^-126, 2^-125) can be dropped too), and so is every
//     later one, all factors being <= 1.
greal power_product(int e, greal y0, greal y1, greal y2, greal y3, greal y4, greal y5, greal y6,
                    greal y7, greal y8, greal y9, greal y10, greal y11, greal y12, greal y13) {
    greal acc = greal(1.0);
    bool any = false;
#define POW_BIT(j) \
    if ((e & (1 << (j))) != 0) { \
        greal next; \
        if (BRIGHT) { \
            bool normal = (floatBitsToInt(acc) >> 23) + (floatBitsToInt(y##j) >> 23) >= 128; \
            greal factor = normal ? y##j : greal(0.0); \
            next = acc * factor; \
        } else { \
            greal product = acc * y##j; \
            next = product < greal(FLUSH_LIMIT) ? greal(0.0) : product; \
        } \
        acc = any ? next : y##j; \
        any = true; \
    }
    POW_BIT(0) POW_BIT(1) POW_BIT(2) POW_BIT(3) POW_BIT(4) POW_BIT(5) POW_BIT(6)
    POW_BIT(7) POW_BIT(8) POW_BIT(9) POW_BIT(10) POW_BIT(11) POW_BIT(12) POW_BIT(13)
    return acc;
}

// (1 - t)^e_m for the baked exponent e_m of material m (t >= 0).
greal integer_power_1m(greal t, uint m) {
    greal c = min(t, greal(1.0));
    greal y0 = greal(1.0) - c;
// (Both candidates are formed first: a select of two plain values stays a select, where glslang
// would turn a select of expressions into a branch.) No operation may meet a denormal (for a normal t
// or t = 0; a denormal t, from an L - Rv whose components are all below 2^-63, is not covered): each
// costs about 100 cycles on x86, and a select does not keep the discarded candidate from being
// computed. So
//   * without BRIGHT, a y below 2^-30 gives 0 instead of its square: every y is then >= 2^-60 or 0
//     (y0 = 1 - c is >= 2^-24 or 0), every square formed, kept or not, is >= 2^-120, and the powers
//     need no flush of their own (a square dropped so is below 2^-60, where they are flushed anyway).
//     Squaring every y down to 2^-60, as before, formed denormal squares that the select then
//     discarded: removing them made the one-light kernel 1.08x to 1.12x faster (docs/design.md).
//   * with BRIGHT, where powers are kept down to 2^-126, a y below 2^-63 is replaced by 0 before it is
//     squared, so every square formed is >= 2^-126 or 0 (the test then precedes the multiply on the
//     chain, one operation more per squaring than without BRIGHT).
#define POW_SQUARE(j, i) \
    c = c * (greal(2.0) - c); \
    greal from_c##j = greal(1.0) - c; \
    greal squared##j; \
    if (BRIGHT) { \
        greal base##j = y##i < greal(POWER_SQUARE_LIMIT) ? greal(0.0) : y##i; \
        squared##j = base##j * base##j; \
    } else { \
        greal product##j = y##i * y##i; \
        squared##j = y##i < greal(SQUARE_FLUSH) ? greal(0.0) : product##j; \
    } \
    greal y##j = c < greal(0.5) ? from_c##j : squared##j;
    POW_SQUARE(1, 0) POW_SQUARE(2, 1) POW_SQUARE(3, 2) POW_SQUARE(4, 3) POW_SQUARE(5, 4)
    POW_SQUARE(6, 5) POW_SQUARE(7, 6) POW_SQUARE(8, 7) POW_SQUARE(9, 8) POW_SQUARE(10, 9)
    POW_SQUARE(11, 10) POW_SQUARE(12, 11) POW_SQUARE(13, 12)
    greal p = greal(1.0);
#define POW_PICK(k, M, E) \
    if ((k) < BAKED_MATERIALS) { \
        greal r = power_product(E, y0, y1, y2, y3, y4, y5, y6, y7, y8, y9, y10, y11, y12, y13); \
        p = ((k) == 0 || m == uint(k)) ? r : p; \
    }
    BAKED_MATERIAL_SLOTS(POW_PICK)
    // >= 2^-60 or 0 without BRIGHT, like exp2_f32's results, so that att x power stays a normal
    // number; >= 2^-126 or 0 with BRIGHT, where the caller flushes (power_min).
    return p;
}
#endif

// ---------------------------------------------------------------------------------------------- f64
#if defined(PRECISION_F64)

// 2^y for y <= 0, relative error ~2 ulp of f64 for y >= -600 (Taylor series to degree 13 on
// [-0.5, 0.5]; the truncation error is 1.7e-16).
// exp2 results below 2^-600 are returned as 0 in f64 (with attenuation >= 2^-400 the product stays a
// normal f64).
#define EXP2_FLUSH_F64 -600.0LF

double exp2_f64(double y) {
    double yc = max(y, EXP2_FLUSH_F64);
    double n = floor(yc + 0.5LF);
    double f = (yc - n) * 0.6931471805599453094LF; // f * ln2 in [-0.3466, 0.3466]
    double p = 1.0LF / 6227020800.0LF;
    p = fma(f, p, 1.0LF / 479001600.0LF);
    p = fma(f, p, 1.0LF / 39916800.0LF);
    p = fma(f, p, 1.0LF / 3628800.0LF);
    p = fma(f, p, 1.0LF / 362880.0LF);
    p = fma(f, p, 1.0LF / 40320.0LF);
    p = fma(f, p, 1.0LF / 5040.0LF);
    p = fma(f, p, 1.0LF / 720.0LF);
    p = fma(f, p, 1.0LF / 120.0LF);
    p = fma(f, p, 1.0LF / 24.0LF);
    p = fma(f, p, 1.0LF / 6.0LF);
    p = fma(f, p, 0.5LF);
    p = fma(f, p, 1.0LF);
    p = fma(f, p, 1.0LF);
    double r = ldexp(p, int(n));
    return y < EXP2_FLUSH_F64 ? 0.0LF : r;
}

// log2(1 - t) for t in [0, 1), as log2_1m_f32 but to f64 accuracy (atanh series to s^10 / 21).
double log2_1m_f64(double t) {
    double x = 1.0LF - t;
    int e;
    double m = frexp(x, e); // m in [0.5, 1)
    bool lo = m < 0.70710678118654752440LF;
    m = lo ? 2.0LF * m : m;
    e = lo ? e - 1 : e;
    double f = e == 0 ? -t : m - 1.0LF;
    double u = f / (2.0LF + f);
    double s = u * u;
    double q = 1.0LF / 21.0LF;
    q = fma(s, q, 1.0LF / 19.0LF);
    q = fma(s, q, 1.0LF / 17.0LF);
    q = fma(s, q, 1.0LF / 15.0LF);
    q = fma(s, q, 1.0LF / 13.0LF);
    q = fma(s, q, 1.0LF / 11.0LF);
    q = fma(s, q, 1.0LF / 9.0LF);
    q = fma(s, q, 1.0LF / 7.0LF);
    q = fma(s, q, 1.0LF / 5.0LF);
    q = fma(s, q, 1.0LF / 3.0LF);
    q = fma(s, q, 1.0LF);
    double ln_m = 2.0LF * u * q;
    return fma(ln_m, 1.4426950408889634074LF, double(e));
}

double pow_1m_f64(double t, double alpha, double zero_pow) {
    double tc = min(t, 1.0LF - 1.1102230246251565e-16LF);
    double p = exp2_f64(alpha * log2_1m_f64(tc));
    return t < 1.0LF ? p : zero_pow;
}
#endif
