/* Relativistic Doppler colour shift and searchlight from precomputed tables: the GLSL of
 * cl/tb_spectral.h (derivation: docs/doppler.md), the same steps in the same order, on the
 * tables of tbuffer/spectral.py (DopplerTables) as row textures. resolve.frag includes it
 * under TB_DOPPLER. exp and log are GLSL's own (tb_exp and tb_log of the kernels are
 * stand-ins for PoCL's slow builtins, of the same accuracy). */
TB_ROWS u_table1d, u_table2d;             /* ln XYZ rows (xyz) */
TB_ROWS u_material;             /* a row per object: x its table material */
uniform vec3 u_xyz_to_rgb[3];   /* rows of the XYZ -> linear Rec.709 matrix */
uniform vec4 u_grid1, u_grid2;  /* -U, 1/h_u, -V, 1/h_v of the 1D and 2D tables */
uniform int u_n1, u_n2, u_spectra, u_searchlight, u_light_table_row;

/* Linear interpolation of n rows from `base`, at fractional node x (clamped). */
vec3 tb_lerp_rows(int base, float x, int n)
{
    x = min(max(x, 0.0), float(n - 1));
    int i = min(int(x), n - 2);
    float f = x - float(i);
    vec3 a = row_at(u_table1d, base + i).xyz, b = row_at(u_table1d, base + i + 1).xyz;
    return a + f * (b - a);
}

vec3 tb_log_xyz_same_frame(int pair, float log_d)
{
    return tb_lerp_rows(pair * (u_n1 + 1), (log_d - u_grid1.x) * u_grid1.y, u_n1);
}

vec3 tb_log_xyz_cross_frame(int pair, int spectrum, float log_d, float log_ddl)
{
    int n2 = u_n2;
    vec3 light = tb_lerp_rows(u_light_table_row + spectrum * u_n1,
                              (log_ddl - u_grid1.z) * u_grid1.w, u_n1);
    float x = min(max((log_d - u_grid2.x) * u_grid2.y, 0.0), float(n2 - 1));
    float y = min(max((log_ddl - u_grid2.z) * u_grid2.w, 0.0), float(n2 - 1));
    int i = min(int(x), n2 - 2), j = min(int(y), n2 - 2);
    float fx = x - float(i), fy = y - float(j);
    int base = (pair * n2 + i) * n2 + j;
    vec3 a = row_at(u_table2d, base).xyz, b = row_at(u_table2d, base + 1).xyz;
    vec3 c = row_at(u_table2d, base + n2).xyz, d = row_at(u_table2d, base + n2 + 1).xyz;
    vec3 ab = a + fy * (b - a), cd = c + fy * (d - c);
    return light + ab + fx * (cd - ab);
}

vec3 tb_doppler_log(int pair, vec3 log_xyz, float log_ddl)
{
    if (u_searchlight != 0)
        return log_xyz + 5.0 * log_ddl;
    float rest_log_y = row_at(u_table1d, pair * (u_n1 + 1) + u_n1).y;
    return log_xyz + (rest_log_y - log_xyz.y);
}

vec3 tb_doppler_light(int material, int spectrum, bool same_frame, float log_d, float log_dl)
{
    int pair = material * u_spectra + spectrum;
    if (same_frame)
        return exp(tb_doppler_log(pair, tb_log_xyz_same_frame(pair, log_d), log_d));
    float v = log_d + log_dl;
    return exp(tb_doppler_log(pair, tb_log_xyz_cross_frame(pair, spectrum, log_d, v), v));
}

/* The sum over a pixel's light terms, as XYZ; consecutive same-frame terms of one spectrum
 * share one lookup (TbDopplerSum). */
struct TbDopplerSum {
    vec3 xyz;
    float pending_w;
    int pending_s;
};

TbDopplerSum tb_sum_init(float ambient)
{
    return TbDopplerSum(vec3(0.0), ambient, 0);     /* the ambient light is white: 0 */
}

TbDopplerSum tb_sum_flush(int material, TbDopplerSum sum, float log_d)
{
    if (sum.pending_w > 0.0)
        sum.xyz += sum.pending_w * tb_doppler_light(material, sum.pending_s, true, log_d, 0.0);
    sum.pending_w = 0.0;
    return sum;
}

TbDopplerSum tb_sum_add(int material, TbDopplerSum sum, int spectrum, bool same_frame,
                        float weight, float log_d, float log_dl)
{
    if (!same_frame) {
        sum.xyz += weight * tb_doppler_light(material, spectrum, false, log_d, log_dl);
        return sum;
    }
    if (spectrum != sum.pending_s) {
        sum = tb_sum_flush(material, sum, log_d);
        sum.pending_s = spectrum;
    }
    sum.pending_w += weight;
    return sum;
}

vec3 tb_xyz_to_rgb(vec3 xyz)
{
    return vec3(tb_dot(u_xyz_to_rgb[0], xyz), tb_dot(u_xyz_to_rgb[1], xyz),
                tb_dot(u_xyz_to_rgb[2], xyz));
}
