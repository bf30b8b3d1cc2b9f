/* Inline stand-ins for OpenCL builtins that this PoCL runs as slow library calls
 * (measured: fma/mad ~40x, any()/max()/select() on vectors several x; DESIGN.md section 4).
 * Plain operators and swizzles compile to native vector instructions. */
#ifndef TB_FAST_H
#define TB_FAST_H

inline float dot3(float3 a, float3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline float maxf(float a, float b) { return a > b ? a : b; }
inline float minf(float a, float b) { return a < b ? a : b; }
inline float absf(float a) { return a < 0.0f ? -a : a; }
inline int maxi(int a, int b) { return a > b ? a : b; }
inline int mini(int a, int b) { return a < b ? a : b; }
inline float dist2(float3 a, float3 b) { float3 d = a - b; return dot3(d, d); }
inline float len3(float3 v) { return sqrt(dot3(v, v)); }
inline float3 unit3(float3 v) { return v * (1.0f / sqrt(dot3(v, v))); }

#endif
