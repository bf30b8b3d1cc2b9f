/* The Time-Buffer's key of a hit at distance s (>= 0) along the pixel's backward light ray
 * on triangle tri: the bits of s inverted in the high word (a nearer hit, a later emission,
 * has the larger key) and the triangle in the low word (of equal s the larger triangle), so
 * that atom_max keeps the most recent emission. The one place the key is formed (raster.cl's
 * merge_keys forms it 8 lanes at a time). */
#ifndef TB_KEYS_H
#define TB_KEYS_H

inline ulong time_key(float s, uint tri)
{
    return ((ulong)(~as_uint(s)) << 32) | (ulong)tri;
}

/* Marks the runs of pixels lo .. hi (cl/tb_types.h TB_RUN_MARKS), where keys were stored */
inline void mark_runs(__global uchar* marks, int lo, int hi)
{
    for (int run = lo / TB_RESOLVE_RUN; run <= hi / TB_RESOLVE_RUN; ++run)
        marks[run] = 1;
}

#endif
