/* Inline stand-ins for OpenCL builtins that this PoCL runs as slow library calls
 * (measured: fma/mad ~40x, any()/max()/select() on vectors several x; docs/ARCHITECTURE.md, PoCL notes).
 * Plain operators and swizzles compile to native vector instructions. */
#ifndef TB_FAST_H
#define TB_FAST_H

/* For functions that return a vector and are big enough that a compiler may keep them as
 * calls: Intel's OpenCL CPU runtime (2026.2) returned shade_hit's float3 one lane shifted,
 * (0, r, g), to most work-items when it did (tests/test_devices.py runs them there). */
#define TB_INLINE inline __attribute__((always_inline))

inline float dot3(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline float3 f3(float x, float y, float z) { return (float3)(x, y, z); }
inline float3 add3(float3 a, float3 b) { return a + b; }
inline float maxf(float a, float b) { return a > b ? a : b; }
inline float minf(float a, float b) { return a < b ? a : b; }
inline float absf(float a) { return a < 0.0f ? -a : a; }
inline int maxi(int a, int b) { return a > b ? a : b; }
inline int mini(int a, int b) { return a < b ? a : b; }
inline float3 min3(float3 a, float3 b) { return (float3)(minf(a.x, b.x), minf(a.y, b.y), minf(a.z, b.z)); }
inline float3 max3(float3 a, float3 b) { return (float3)(maxf(a.x, b.x), maxf(a.y, b.y), maxf(a.z, b.z)); }
inline float dist2(float3 a, float3 b) { float3 d = a - b; return dot3(d, d); }
inline float dist2_2(float2 a, float2 b) { float2 d = a - b; return d.x * d.x + d.y * d.y; }
/* sqrt, floor and ceil as LLVM intrinsics (correctly rounded / exact, as the builtins):
 * PoCL's builtins are never-inline library calls, which keep a kernel from being
 * vectorised across work-items at all. */
inline float sqrtf_(float x) { return __builtin_sqrtf(x); }
inline float floorf_(float x) { return __builtin_floorf(x); }
inline float ceilf_(float x) { return __builtin_ceilf(x); }
/* Cross product written out (the builtin is a library call), so that cross3(a, b) ==
 * -cross3(b, a) bit for bit under FP_CONTRACT off. */
inline float3 cross3(float3 a, float3 b)
{
    return (float3)(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
inline float len3(float3 v) { return sqrtf_(dot3(v, v)); }
inline float3 unit3(float3 v) { return v * (1.0f / sqrtf_(dot3(v, v))); }

#endif
