// Arithmetic types for the three precision variants of the lighting kernel.
//
//   greal  magnitudes (positions, distances, attenuation, colours, the specular power): f32, or f64 in
//          the f64 variant.
//   real   directions (unit vectors N, V, L, H and their dot products):            f16, f32 or f64.
//   areal  the per-pixel sums:                                                      f32, or f64.
//
// The f16 variant therefore does its vector math in f16 but never forms a magnitude in f16: positions
// and d^2 leave f16's range (65504) at distances of about 256, and a bright light times a close
// attenuation would too. Each light vector is normalised in f32 and only then rounded to f16.

#if defined(PRECISION_F64)
#define greal double
#define gvec3 dvec3
#define gvec4 dvec4
#define real double
#define rvec3 dvec3
#define rvec4 dvec4
#define areal double
#define avec3 dvec3
#define REAL_MAX 1.7976931348623157e308LF
#define GREAL_MAX 1.7976931348623157e308LF
#elif defined(PRECISION_F16)
#extension GL_EXT_shader_explicit_arithmetic_types_float16 : require
#define greal float
#define gvec3 vec3
#define gvec4 vec4
#define real float16_t
#define rvec3 f16vec3
#define rvec4 f16vec4
#define areal float
#define avec3 vec3
#define REAL_MAX float16_t(65504.0)
#define GREAL_MAX 3.4028234663852886e38
#else
#define greal float
#define gvec3 vec3
#define gvec4 vec4
#define real float
#define rvec3 vec3
#define rvec4 vec4
#define areal float
#define avec3 vec3
#define REAL_MAX 3.4028234663852886e38
#define GREAL_MAX 3.4028234663852886e38
#endif

// Largest coordinate magnitude of a G-buffer position, light position or eye (2^62). Differences of two
// such coordinates stay below 2^63, so |d|^2 <= 3 * 2^126 never overflows f32. Pixels outside it are
// background; the host rejects scenes outside it.
#define COORD_LIMIT 4.611686018427388e18
#define COORD_LIMIT_BITS 0x5e800000u // floatBitsToUint(COORD_LIMIT): biased exponent 62 + 127

// A light or the eye whose squared distance from P is below 2^-126 (f32's smallest normal number;
// distance 2^-63) lies at P, as in the reference (model::COINCIDENT). Below it f32's d^2 is a denormal
// with too few bits to normalise the offset by.
#define COINCIDENT_D2 1.1754943508222875e-38

// Attenuation below this is flushed to zero (denormal guard, see phong.glsl): 2^-60 in f32 and f16,
// 2^-400 in f64 (whose own denormals start at 2^-1022). In f32 and f16 it is also the power's flush for
// lights that are not bright (see power_min in phong.glsl).
#if defined(PRECISION_F64)
#define FLUSH_LIMIT 3.872591914849318e-121LF
#else
#define FLUSH_LIMIT 8.673617379884035e-19
#endif

// f32 powers (x^alpha, greal in f32 and f16): 2^-126, the smallest normal f32, below which every power
// is returned as 0; 2^-63, below which a power is not squared with BRIGHT (its square would be a
// denormal; without BRIGHT the limit is SQUARE_FLUSH, 2^-30); and
// 2^40, the attenuation (colour-scaled: see layout::colour_scale) from which a light is bright and its
// powers are kept down to 2^-126 (2^-125 for exp2) instead of 2^-60 (phong.glsl, power_min).
#define POWER_FLOOR 1.1754943508222875e-38
#define POWER_SQUARE_LIMIT 1.0842021724855044e-19
// 2^-30: without BRIGHT, a power below it is not squared (its square would be flushed): mathx.glsl.
#define SQUARE_FLUSH 9.313225746154785e-10
#define BRIGHT_ATTENUATION 1099511627776.0
