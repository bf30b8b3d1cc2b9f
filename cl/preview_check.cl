/* cl/tb_preview.h's store_preview_run, as resolve calls it, on the host's floats, for
 * tests/test_device_preview.py (which holds it against image.preview_rgb8 on every float
 * where an 8-bit value steps up, and on NaN, the infinities and subnormals). A work-item
 * per run of 16 RGB pixels. */
#include "tb_preview.h"

__kernel void preview_check(__global const float* rgb, __global const uint* preview_table,
                            int4 preview_range, __global uchar* preview_out, int pixels)
{
    int first = get_global_id(0) * 16;
    if (first < pixels)
        store_preview_run(rgb, first, min(16, pixels - first), preview_table, preview_range,
                          preview_out);
}
