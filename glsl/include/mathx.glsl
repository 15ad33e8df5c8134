// Elementary functions the kernel needs with known accuracy: log2 and exp2 by range reduction and a
// polynomial, in f32 and (because GLSL has none) in f64, plus a cancellation-free x^alpha for x = 1 - t.
//
// None of these contain control flow: lavapipe turns any branch around the light code into per-lane
// gathers of the light data (see docs/design.md), so every choice below is a select.

// 2^-60: exp2 results below this are returned as exactly 0. The contribution they would make is at most
// 2^-60 * |ks * is * att|, far below f32 resolution, and it keeps denormals (100x slower on x86) away.
#define EXP2_FLUSH -60.0

// ---------------------------------------------------------------------------------------------- f32

// 2^y for y <= 0 (larger y is not needed: x^alpha with x <= 1). Relative error ~2 ulp for y >= -60.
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
// (1 - t)^e for an integer e in [0, 2^14) by repeated squaring, with x = 1 - t carried as its
// complement: c_0 = min(t, 1) and c_{j+1} = c_j (2 - c_j) = 1 - (1 - c_j)^2, so c_j = 1 - x^(2^j).
// Two powers combine as a + b - a b = 1 - (1 - a)(1 - b). 1 - x is never rounded on the way, so
// near the highlight (t tiny) the squarings only double t, exactly. Each step's rounding is relative to
// c, and 1 - c shrinks it, so the result's error is absolute: a few ulp of 1 per squaring and product
// (docs/numerics.md), where exp2(e log2 x) errs relative to the result. e = 0 gives 1, also for x = 0.
// The exponents are specialisation constants: every test of a bit folds away, and NIR drops the
// squarings no exponent needs.

// The complement 1 - x^e of the product of x^(2^j) over e's set bits j.
greal complement_power(int e, greal c[14]) {
    greal acc = greal(0.0);
    bool any = false;
#define POW_BIT(j) \
    if ((e & (1 << (j))) != 0) { \
        acc = any ? acc + c[j] - acc * c[j] : c[j]; \
        any = true; \
    }
    POW_BIT(0) POW_BIT(1) POW_BIT(2) POW_BIT(3) POW_BIT(4) POW_BIT(5) POW_BIT(6)
    POW_BIT(7) POW_BIT(8) POW_BIT(9) POW_BIT(10) POW_BIT(11) POW_BIT(12) POW_BIT(13)
    return acc;
}

// (1 - t)^e_m for the baked exponent e_m of material m (t >= 0; t >= 1 gives 0, or 1 for e_m = 0).
greal integer_power_1m(greal t, uint m) {
    greal c[14];
    c[0] = min(t, greal(1.0));
#define POW_SQUARE(j) c[j] = c[(j) - 1] * (greal(2.0) - c[(j) - 1]);
    POW_SQUARE(1) POW_SQUARE(2) POW_SQUARE(3) POW_SQUARE(4) POW_SQUARE(5) POW_SQUARE(6) POW_SQUARE(7)
    POW_SQUARE(8) POW_SQUARE(9) POW_SQUARE(10) POW_SQUARE(11) POW_SQUARE(12) POW_SQUARE(13)
    greal q = greal(0.0);
#define POW_PICK(k, M, E) \
    if ((k) < BAKED_MATERIALS) { \
        greal r = complement_power(E, c); \
        q = ((k) == 0 || m == uint(k)) ? r : q; \
    }
    BAKED_MATERIAL_SLOTS(POW_PICK)
    return greal(1.0) - q;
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
