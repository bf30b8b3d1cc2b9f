/* Sizes and member offsets of the shared structs as this device's compiler lays them out,
 * for tests/test_layouts.py (which compares them with tbuffer/pipeline/layouts.py).
 *
 * Built with -DTB_LAYOUT=<list>: the entries S(Struct) and M(Struct,member), one per struct
 * and member of the host's dtypes, in the order the host reads the results back. */
#include "tb_types.h"
#include "tb_spectral.h"

#define S(type) out[i++] = (ulong)sizeof(type);
#define M(type, member) out[i++] = (ulong)__builtin_offsetof(type, member);

__kernel void layout_check(__global ulong* out)
{
    if (get_global_id(0) != 0)
        return;
    int i = 0;
    TB_LAYOUT
}
