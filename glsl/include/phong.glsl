// The Phong / Blinn-Phong light terms, written once for every precision variant.
//
//   I = ka*ia + sum_m att_m * (kd * max(N.L_m, 0) * id_m + ks * spec_m * is_m)
//
// Conventions shared with the CPU reference (src/reference.rs) and documented in docs/numerics.md:
//   * normalize(0) = 0. A light exactly at P, or the eye exactly at P, gives a zero vector: N.L = 0, so
//     that light contributes nothing; with V = 0, R.V = 0.
//   * specular only where N.L > 0; x^0 = 1 including 0^0.
//   * Blinn-Phong with L + V = 0: H = 0, so N.H = 0.
//
// Everything here is straight-line code (selects, no branches) -- see mathx.glsl for why.

struct Surface {
    gvec3 P;        // world position
    rvec3 N;        // unit normal
    rvec3 V;        // unit vector to the eye (0 if the eye is at P)
    rvec3 Rv;       // V mirrored about N: R.V = L.Rv for R = reflect(-L, N)
    greal alpha;    // shininess (f32 in the f16 variant: 1e6 is beyond f16)
    greal zero_pow; // alpha == 0 ? 1 : 0, i.e. 0^alpha
    real t_min;     // 1 when V = 0 (eye at P): then R.V = 0, though |L - Rv|^2 / 2 would say 1/2
    uint material;  // index into the material table (picks the baked exponent with INTEGER_POWER)
};

// Per-pixel sums of the light terms before the material colours multiply them. With COMPENSATED the
// sums are Kahan-compensated (the *_c terms carry the rounding error of each addition).
struct Sums {
    avec3 diffuse;  // sum att * max(N.L, 0) * id
    avec3 specular; // sum att * spec * is
    avec3 diffuse_c;
    avec3 specular_c;
    // ONE_LIGHT (one light in the dispatch, not bright: shade.comp): that light's specular power and
    // its is x att (0 where N.L <= 0), kept apart so that the material's ks multiplies the weight,
    // not the power: the power, the end of the longest dependency chain, then meets one multiply and
    // one add.
    greal power;
    avec3 spec_weight;
};

// acc += v, compensated (Kahan) when COMPENSATED, else a plain sum.
void accumulate(inout avec3 sum, inout avec3 comp, avec3 v) {
    if (COMPENSATED) {
        precise avec3 y = v - comp;
        precise avec3 t = sum + y;
        comp = (t - sum) - y;
        sum = t;
    } else {
        sum += v;
    }
}

// Length-safe scaling of a finite, nonzero v (the G-buffer normal, once the background test has
// passed) before it is normalised, given m_bits, the bit pattern of max|v_i| (abs_bits_max in
// shade.comp): v times a power of two near 1/max|v_i| (exact, integer ops only), so that lengths from
// 1e-38 to 3e38 neither underflow nor overflow. Having the maximum as bits from the background test
// saves the float max and the zero test. Returns u with max |u_i| in [1, 4), so |u|^2 lies in [1, 48).
vec3 scaled_normal_f32(vec3 v, uint m_bits) {
    int e = clamp(int(m_bits >> 23), 1, 253);
    return v * uintBitsToFloat(uint(254 - e) << 23); // v * 2^(127 - e)
}

// The unit normal from u = scaled_normal_f32(...) and l2 = |u|^2. A device that flushes denormals
// (Vulkan allows it without DenormPreserve) makes a denormal normal's u zero: N = 0 then (ambient only)
// rather than 0 x inf = NaN.
vec3 unit_normal_f32(vec3 u, float l2) {
    return l2 > 0.0 ? u * inversesqrt(l2) : vec3(0.0);
}

// Normalisation for vectors whose squared length cannot overflow (differences of coordinates within
// +-2^62). Returns 0 when the squared length is below COINCIDENT_D2 (the points coincide).
vec3 normalize0_f32(vec3 v) {
    float l2 = dot(v, v);
    return l2 >= COINCIDENT_D2 ? v * inversesqrt(l2) : vec3(0.0);
}

#if defined(PRECISION_F64)
dvec3 safe_normalize_f64(dvec3 v) {
    double m = max(max(abs(v.x), abs(v.y)), abs(v.z));
    dvec3 u = v / max(m, 2.2250738585072014e-308LF);
    double l2 = dot(u, u);
    return m > 0.0LF ? u * inversesqrt(l2) : dvec3(0.0LF);
}
dvec3 normalize0_f64(dvec3 v) {
    double l2 = dot(v, v);
    return l2 >= double(COINCIDENT_D2) ? v * inversesqrt(l2) : dvec3(0.0LF);
}
#define safe_normalize safe_normalize_f64
#define normalize0 normalize0_f64
#define pow_1m pow_1m_f64
#else
#define normalize0 normalize0_f32
#define pow_1m pow_1m_f32
#endif

// The specular power, R.V^alpha or N.H^alpha, for unit L (or L = 0), whatever the sign of N.L (see
// specular_factor). Model and accuracy are specialisation constants: the unused paths are removed
// before code generation. The direction math runs in `real` (f16 in the f16 variant); the power and
// the result are in `greal`. The result is finite, in [0, 1].
greal specular_power(Surface s, rvec3 L) {
    real base;   // R.V (Phong) or N.H (Blinn-Phong)
    real t;      // 1 - base, computed without cancellation
    if (BLINN) {
        rvec3 h = L + s.V;
        real h2 = dot(h, h);
        rvec3 H = h2 > real(0.0) ? h * inversesqrt(h2) : rvec3(0.0);
        base = dot(s.N, H);
        rvec3 dh = s.N - H;
        t = h2 > real(0.0) ? real(0.5) * dot(dh, dh) : real(1.0);
    } else {
        base = dot(L, s.Rv);
        rvec3 dr = L - s.Rv;
        // 1 - R.V = |L - Rv|^2 / 2 holds for unit Rv; with the eye at P (V = Rv = 0) R.V is 0.
        t = max(real(0.5) * dot(dr, dr), s.t_min);
    }
    greal p;
    if (SPECULAR_MODE == 0) {
        // fast: the driver's pow, with 0^0 = 1 restored (lavapipe returns pow(0, 0) = 0). The base is
        // clamped to 1 too: R.V or N.H rounded above 1 (by 2^-11 in f16) would make x^alpha grow
        // without bound at high shininess, to infinity, where the true power is at most 1.
        greal x = clamp(greal(base), greal(0.0), greal(1.0));
#if defined(PRECISION_F64)
        // GLSL has no f64 pow: the same evaluation as the accurate path, but from 1 - R.V.
        p = pow_1m(greal(1.0) - x, s.alpha, s.zero_pow);
#else
        p = x > greal(0.0) ? pow(x, s.alpha) : s.zero_pow;
#endif
    } else if (SPECULAR_MODE == 2) {
        // Schlick's rational approximation x / (alpha - alpha x + x) = x / (alpha t + x).
        greal x = max(greal(base), greal(0.0));
        p = x > greal(0.0) ? x / (s.alpha * greal(t) + x) : s.zero_pow;
    } else {
        // accurate: x^alpha = exp2(alpha * log2(1 - t)) with t = |L - Rv|^2 / 2 (or |N - H|^2 / 2).
#if !defined(PRECISION_F64)
        if (INTEGER_POWER) {
            p = integer_power_1m(greal(t), s.material);
        } else {
            p = pow_1m(greal(t), s.alpha, s.zero_pow);
        }
#else
        p = pow_1m(greal(t), s.alpha, s.zero_pow);
#endif
    }
    return p;
}
// The specular factor spec(L), given n_dot_l = N.L: the power where N.L > 0, else 0.
greal specular_factor(Surface s, rvec3 L, real n_dot_l) {
    greal p = specular_power(s, L);
    return n_dot_l > real(0.0) ? p : greal(0.0);
}

// Attenuation factors below FLUSH_LIMIT (2^-60) are flushed to zero. x86 without flush-to-zero spends
// ~100 cycles on every denormal operation, which made a far-light scene 5x slower on lavapipe; with
// att >= 2^-60 and the power flushed by power_min, att * spec stays a normal number.
// The dropped contribution is at most 2^-60 * |colour| per light (docs/numerics.md). f16 needs none:
// lavapipe evaluates f16 in f32 registers, where an f16 denormal is a normal number.
greal flush_att(greal att) {
#if defined(PRECISION_F16)
    return att;
#else
    return att < greal(FLUSH_LIMIT) ? greal(0.0) : att;
#endif
}

// hi + lo - P for a position stored as hi + lo (lo: the residual of rounding it to the storage
// precision). hi - P is exact for hi and P within a factor 2 of each other (Sterbenz), which is where
// the precision matters, so the offset is as accurate as if the position had twice the bits. f64
// stores no residual.
gvec3 offset_from(gvec3 hi, gvec3 lo, gvec3 P) {
#if defined(PRECISION_F64)
    return hi - P;
#else
    precise gvec3 d = hi - P;
    precise gvec3 r = d + lo;
    return r;
#endif
}

// Unit vector from P towards a point light and its attenuation, scaled by the light's colour scale
// s (a power of two; its colours arrive divided by s, see layout::colour_scale): s/(a d^2 + b d + c),
// or att_coef.w = s/c from the host. Returns L = 0 for a light at P (closer than 2^-63:
// COINCIDENT_D2). The denominator is evaluated as (a d + b) d + c, which never forms d^2 (it overflows
// only when the true denominator does, and then att = 0 is right). Lg is L in greal (f32 in the f16
// variant), for the spot cone.
void point_geometry(gvec4 light_pos, gvec4 light_lo, gvec4 att_coef, greal scale, gvec3 P, out rvec3 L,
                    out gvec3 Lg, out greal att) {
    gvec3 lv = offset_from(light_pos.xyz, light_lo.xyz, P);
    greal d2 = dot(lv, lv);
    greal inv = d2 >= greal(COINCIDENT_D2) ? inversesqrt(d2) : greal(0.0);
    Lg = lv * inv;
    // f16: the unit direction is formed in f32 and only then rounded, so d^2 never meets f16's range.
    L = rvec3(Lg);
    if (ATTENUATION == 2) {
        greal d = d2 * inv;
        greal den = fma(fma(att_coef.x, d, att_coef.y), d, att_coef.z);
        att = flush_att(min(scale / den, GREAL_MAX));
    } else {
        att = att_coef.w; // s / c, computed on the host: no distance needed
    }
    if (RANGE) {
        att = d2 <= light_pos.w ? att : greal(0.0); // glTF range cutoff (w = range^2)
    }
}

// The power below which a point or spot light's specular power is flushed to 0, given its attenuation
// (colour-scaled: the light's colours are at most 2, layout::colour_scale). Powers are >= 2^-126 or 0
// (mathx.glsl; exp2's >= 2^-125.5), and in f32 att >= 2^-60 or 0 (flush_att). A light with att < 2^40
// flushes its powers below 2^-60: it drops at most 2^-60 x att x is < 2^-19 per light and att x power
// stays >= 2^-120, a normal number. A brighter one keeps them down to 2^-126 (exp2 and power_product
// return 0 below 2^-125), so that it drops at most 2^-125 x att x is (2^-24 for att up to 2^100),
// where a flush at 2^-60 dropped up to 2^-60 x att x is -- a specular tail of 1e11 under a light of
// colour 1e30. Directional lights carry theirs in direction.w (layout::dir_power_min). In f64 nothing
// needs flushing (exp2 stops at 2^-600).
greal power_min(greal att) {
#if defined(PRECISION_F64)
    return greal(0.0);
#else
    return att >= greal(BRIGHT_ATTENUATION) ? greal(POWER_FLOOR) : greal(FLUSH_LIMIT); // used with BRIGHT
#endif
}

// Adds one light's terms. Magnitudes (attenuation, colours, sums) stay in greal/areal even in the f16
// variant, so no product can leave f16's range; only the unit-vector math is in f16. p_min: powers
// below it are flushed (power_min).
void add_light(Surface s, rvec3 L, greal att, gvec3 id, gvec3 is, greal p_min, inout Sums acc) {
    real n_dot_l = dot(s.N, L);
    greal w = max(greal(n_dot_l), greal(0.0)) * att;
    accumulate(acc.diffuse, acc.diffuse_c, avec3(id * w));
    if (SPECULAR) {
        // Without BRIGHT the accurate powers arrive flushed below 2^-60 already (mathx.glsl).
        greal p = specular_power(s, L);
        p = BRIGHT && p < p_min ? greal(0.0) : p;
        // Specular only where N.L > 0: the test is on the attenuation, off the power's chain (p is
        // finite, so p x 0 = 0).
        greal att_s = n_dot_l > real(0.0) ? att : greal(0.0);
        if (ONE_LIGHT) {
            acc.power = p;
            acc.spec_weight = avec3(is * att_s);
        } else {
            accumulate(acc.specular, acc.specular_c, avec3(is * (p * att_s)));
        }
    }
}

// Smooth cone falloff of a spot light: 0 outside the outer cone, 1 inside the inner cone, smoothstep
// between (in cos angle). axis_outer.xyz is the unit direction the spot points along. The cosines are
// carried as complements, t = 1 - cos: for the angle between the axis and P - light it is
// |L + axis|^2 / 2 (L and the axis unit vectors), which does not cancel near the axis as 1 - cos does;
// the host gives t_outer (axis_outer.w) and 1 / (t_outer - t_inner) (cone.y), from 2 sin^2(angle / 2)
// in f64. Then x = (cos - cos_outer) / (cos_inner - cos_outer) = (t_outer - t) / (t_outer - t_inner).
greal spot_falloff(gvec3 L, gvec4 axis_outer, gvec4 cone) {
    gvec3 u = L + axis_outer.xyz;
    greal t = greal(0.5) * dot(u, u);
    greal x = clamp((axis_outer.w - t) * cone.y, greal(0.0), greal(1.0));
    return x * x * (greal(3.0) - greal(2.0) * x);
}
