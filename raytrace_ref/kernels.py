"""Fused per-ray loops of the reference tracer (numba, compiled once and cached on disk).

Each function does, in one pass over a chunk of rays, what tracer.py / embree_scene.py /
shading.py spell out as numpy passes, with the same formulas in the same order (so the
results agree to float rounding): frame transforms and float32 Embree inputs, the exact
float64 plane parameter of a hit, the Lambert local colour of an opaque diffuse hit
(retarded light, aberrated incidence, cosine law), and the scatter of radiance into pixels.
They are the tracer's own code: nothing here is shared with the T-Buffer's kernels.

All run without the GIL (nogil=True), so worker threads intersect and shade chunks in
parallel. Matrices are 4x4 event matrices acting on (x, y, z, t) column vectors.
"""
from __future__ import annotations

import math
import time

import numpy as np

from numba import njit

FAR = 1e37          # Embree's "no limit" tfar (float32)

_JIT = dict(cache=True, nogil=True, error_model="numpy", fastmath=False)


@njit(inline="always", **_JIT)
def apply3(m, a, b, c, d):
    """The spatial rows of the 4x4 event matrix m applied to (a, b, c, d) (d: the time)."""
    return (a * m[0, 0] + b * m[0, 1] + c * m[0, 2] + d * m[0, 3],
            a * m[1, 0] + b * m[1, 1] + c * m[1, 2] + d * m[1, 3],
            a * m[2, 0] + b * m[2, 1] + c * m[2, 2] + d * m[2, 3])


@njit(inline="always", **_JIT)
def pixel_direction(xs, ys, width, height, th, aspect, fwd, right, up):
    """Unit backward direction through the continuous pixel coordinates (xs, ys): the
    formula of tbuffer.camera.CameraBasis.pixel_directions."""
    sx = (xs / width * 2.0 - 1.0) * th * aspect
    sy = (1.0 - ys / height * 2.0) * th
    d0 = fwd[0] + sx * right[0] + sy * up[0]
    d1 = fwd[1] + sx * right[1] + sy * up[1]
    d2 = fwd[2] + sx * right[2] + sy * up[2]
    r = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    return d0 / r, d1 / r, d2 / r


@njit(**_JIT)
def frame_queries(m, x, t, u, ut, best_lam, lam_max, end_gap, lo, hi,
                  org, dirn, tfar, idx):
    """Rays (x + lam u, t + lam ut) in S -> Embree inputs in the frame of m.

    m (4, 4) object_from_camera; x, u (N, 3), t, ut, best_lam (N,) float64; lam_max (N,)
    or empty (no limit); end_gap as in FrameScenes.nearest; lo, hi (3,) the frame's
    padded bounding box (a ray whose entry into it lies beyond its tfar cannot hit
    anything nearer there and is not queried). Writes org, dirn (N, 3), tfar (N,)
    float32 and idx (N,) int64 (rows queried); returns how many.
    """
    n = t.shape[0]
    has_max = lam_max.shape[0] == n
    k = 0
    for i in range(n):
        xf0, xf1, xf2 = apply3(m, x[i, 0], x[i, 1], x[i, 2], t[i])
        uf0, uf1, uf2 = apply3(m, u[i, 0], u[i, 1], u[i, 2], ut[i])
        tf = min(best_lam[i] * (1.0 + 1e-6), FAR)
        if has_max:
            limit = lam_max[i]
            if end_gap > 0.0:
                limit = limit - end_gap / max(math.sqrt(uf0 * uf0 + uf1 * uf1 + uf2 * uf2),
                                              1e-300)
            tf = min(tf, limit)
        if not tf > 0.0:
            continue
        # Slab test against the padded box: the nearest lam it could hold.
        enter = 0.0
        leave = tf
        ok = True
        for a in range(3):
            o = xf0 if a == 0 else (xf1 if a == 1 else xf2)
            d = uf0 if a == 0 else (uf1 if a == 1 else uf2)
            if d == 0.0:
                if o < lo[a] or o > hi[a]:
                    ok = False
                    break
            else:
                l1 = (lo[a] - o) / d
                l2 = (hi[a] - o) / d
                if l1 > l2:
                    l1, l2 = l2, l1
                if l1 > enter:
                    enter = l1
                if l2 < leave:
                    leave = l2
                if not enter <= leave:
                    ok = False
                    break
        if not ok:
            continue
        org[k, 0] = xf0
        org[k, 1] = xf1
        org[k, 2] = xf2
        dirn[k, 0] = uf0
        dirn[k, 1] = uf1
        dirn[k, 2] = uf2
        tfar[k] = tf
        idx[k] = i
        k += 1
    return k

@njit(**_JIT)
def take_hits(prim, idx, k, tri_of_prim, v0, normal, m, x, t, u, ut, best_lam, best_tri):
    """Embree's primIDs prim (k,) for rows idx -> the exact float64 plane parameter of
    each hit; keep it where it is nearer than best_lam (N,), with its triangle."""
    for j in range(k):
        p = prim[j]
        if p < 0:
            continue
        i = idx[j]
        tri = tri_of_prim[p]
        xf0, xf1, xf2 = apply3(m, x[i, 0], x[i, 1], x[i, 2], t[i])
        uf0, uf1, uf2 = apply3(m, u[i, 0], u[i, 1], u[i, 2], ut[i])
        n0, n1, n2 = normal[tri, 0], normal[tri, 1], normal[tri, 2]
        num = (v0[tri, 0] - xf0) * n0 + (v0[tri, 1] - xf1) * n1 + (v0[tri, 2] - xf2) * n2
        den = uf0 * n0 + uf1 * n1 + uf2 * n2
        lam = num / den
        # A ray lying in the triangle's plane has no usable plane parameter.
        if math.isfinite(lam):
            lam = max(lam, 0.0)
        else:
            lam = math.inf
        if lam < best_lam[i]:
            best_lam[i] = lam
            best_tri[i] = tri

@njit(**_JIT)
def camera_rays(px, py, first, spp1, width, height, th, aspect, fwd, right, up, position,
                t_from, ut, weight, x_out, t_out, u_out, ut_out, weight_out, pixel_out):
    """Camera rays of pixels first .. first + n - 1 (row-major, n = len(t_out)): events
    (position, t_from) with unit backward directions through the pixel centres (spp1) or
    the continuous coordinates px, py (P,), 4-direction time part ut, throughput weight.
    The directions are pixel_direction's."""
    n = t_out.shape[0]
    row = first // width
    col = first - row * width
    for j in range(n):
        if spp1:
            xs = col + 0.5
            ys = row + 0.5
        else:
            xs = px[first + j]
            ys = py[first + j]
        u_out[j, 0], u_out[j, 1], u_out[j, 2] = pixel_direction(xs, ys, width, height, th,
                                                                aspect, fwd, right, up)
        for k in range(3):
            x_out[j, k] = position[k]
            weight_out[j, k] = weight
        t_out[j] = t_from
        ut_out[j] = ut
        pixel_out[j] = first + j
        col += 1
        if col == width:
            col = 0
            row += 1

@njit(inline="always", **_JIT)
def barycentric(vv, r, p0, p1, p2):
    """Barycentric coordinates (w0, w1, w2) of point p in triangle vv[r] (3, 3), p projected
    onto its plane (dot-product form)."""
    a0, a1, a2 = vv[r, 1, 0] - vv[r, 0, 0], vv[r, 1, 1] - vv[r, 0, 1], vv[r, 1, 2] - vv[r, 0, 2]
    b0, b1, b2 = vv[r, 2, 0] - vv[r, 0, 0], vv[r, 2, 1] - vv[r, 0, 1], vv[r, 2, 2] - vv[r, 0, 2]
    q0, q1, q2 = p0 - vv[r, 0, 0], p1 - vv[r, 0, 1], p2 - vv[r, 0, 2]
    d00 = a0 * a0 + a1 * a1 + a2 * a2
    d01 = a0 * b0 + a1 * b1 + a2 * b2
    d11 = b0 * b0 + b1 * b1 + b2 * b2
    d20 = q0 * a0 + q1 * a1 + q2 * a2
    d21 = q0 * b0 + q1 * b1 + q2 * b2
    den = d00 * d11 - d01 * d01
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    return 1.0 - w1 - w2, w1, w2


@njit(inline="always", **_JIT)
def texel(texels, info, t, u, v):
    """Bilinear texel (r, g, b) of texture t (info[t]: first texel, width, height; rows from
    the image's top) at (u, v), v = 0 the bottom row; wrap mode repeat."""
    first, w, h = info[t, 0], info[t, 1], info[t, 2]
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    fx, fy = math.floor(x), math.floor(y)
    ax, ay = x - fx, y - fy
    c0, r0 = int(fx) % w, int(fy) % h
    c1, r1 = (c0 + 1) % w, (r0 + 1) % h
    i00, i01 = first + r0 * w + c0, first + r0 * w + c1
    i10, i11 = first + r1 * w + c0, first + r1 * w + c1
    w00, w01 = (1.0 - ay) * (1.0 - ax), (1.0 - ay) * ax
    w10, w11 = ay * (1.0 - ax), ay * ax
    return (w00 * texels[i00, 0] + w01 * texels[i01, 0] + w10 * texels[i10, 0] + w11 * texels[i11, 0],
            w00 * texels[i00, 1] + w01 * texels[i01, 1] + w10 * texels[i10, 1] + w11 * texels[i11, 1],
            w00 * texels[i00, 2] + w01 * texels[i01, 2] + w10 * texels[i10, 2] + w11 * texels[i11, 2])


@njit(**_JIT)
def shade_simple(x, t, u, ut, weight, lam, tri, frame_of_tri, simple_of_tri, normal,
                 corner_row, corner_vertex, corner_normal, corner_smooth, corner_uv,
                 corner_factor, corner_texture, texels, texture_info, color, diffuse,
                 obj_from_cam, cam_from_obj, lambert, ambient, background,
                 light_frame, light_pos, light_rgb, c, out_rgb, out_ok):
    """Radiance of the rays that need no secondary rays: misses (background) and hits
    on opaque, diffuse, unlit-by-shadow-rays surfaces (simple_of_tri). out_rgb (N, 3)
    gets weight x radiance; out_ok (N,) True where done here (the rest, live hits on
    other surfaces, go to the general numpy path).

    Lambert, per light at rest in frame L, receiver in frame f (shading.py): the
    receiver event in S_L, the photon from the retarded emission event, carried into
    S_f, gives the incident direction and distance; weight max(0, cos) / r^2.
    Smooth or textured triangles (corner_row[k] >= 0; corner_row empty when there are none):
    at the hit's barycentric coordinates in corner_vertex, the colour is multiplied by the
    row's corner_factor and, for a textured one (corner_texture >= 0), by its texel at the
    interpolated corner_uv; a smooth one's cosine takes the interpolated corner_normal,
    normalised and turned with the triangle's normal, and no light from behind the
    triangle's own plane.
    """
    n = t.shape[0]
    nl = light_frame.shape[0]
    any_corners = corner_row.shape[0] > 0
    for i in range(n):
        out_ok[i] = False
        out_rgb[i, 0] = 0.0
        out_rgb[i, 1] = 0.0
        out_rgb[i, 2] = 0.0
        w0, w1, w2 = weight[i, 0], weight[i, 1], weight[i, 2]
        if not max(w0, max(w1, w2)) > 0.0:
            out_ok[i] = True           # a dead ray: nothing to add
            continue
        k = tri[i]
        if k < 0:
            out_rgb[i, 0] = w0 * background[0]
            out_rgb[i, 1] = w1 * background[1]
            out_rgb[i, 2] = w2 * background[2]
            out_ok[i] = True
            continue
        if not simple_of_tri[k]:
            continue
        f = frame_of_tri[k]
        m = obj_from_cam[f]
        s = lam[i]
        c0, c1, c2 = color[k, 0], color[k, 1], color[k, 2]
        row = corner_row[k] if any_corners else -1
        p0 = p1 = p2 = 0.0
        uf0 = uf1 = uf2 = 0.0
        if lambert or row >= 0:
            uf0, uf1, uf2 = apply3(m, u[i, 0], u[i, 1], u[i, 2], ut[i])
            xf0, xf1, xf2 = apply3(m, x[i, 0], x[i, 1], x[i, 2], t[i])
            p0 = xf0 + s * uf0                     # hit point in S_f
            p1 = xf1 + s * uf1
            p2 = xf2 + s * uf2
        smooth = False
        bw0, bw1, bw2 = 1.0, 0.0, 0.0
        if row >= 0:
            bw0, bw1, bw2 = barycentric(corner_vertex, row, p0, p1, p2)
            c0 *= corner_factor[row, 0]
            c1 *= corner_factor[row, 1]
            c2 *= corner_factor[row, 2]
            tx = corner_texture[row]
            if tx >= 0:
                tu = bw0 * corner_uv[row, 0, 0] + bw1 * corner_uv[row, 1, 0] + bw2 * corner_uv[row, 2, 0]
                tv = bw0 * corner_uv[row, 0, 1] + bw1 * corner_uv[row, 1, 1] + bw2 * corner_uv[row, 2, 1]
                t0, t1, t2 = texel(texels, texture_info, tx, tu, tv)
                c0, c1, c2 = c0 * t0, c1 * t1, c2 * t2
            smooth = corner_smooth[row]
        if lambert:
            speed = math.sqrt(uf0 * uf0 + uf1 * uf1 + uf2 * uf2)
            in0, in1, in2 = uf0 / speed, uf1 / speed, uf2 / speed
            g0, g1, g2 = normal[k, 0], normal[k, 1], normal[k, 2]
            flip = g0 * in0 + g1 * in1 + g2 * in2 > 0.0    # face the viewer
            if flip:
                g0, g1, g2 = -g0, -g1, -g2
            h0, h1, h2 = g0, g1, g2                     # the cosine law's normal
            if smooth:
                h0 = bw0 * corner_normal[row, 0, 0] + bw1 * corner_normal[row, 1, 0] + bw2 * corner_normal[row, 2, 0]
                h1 = bw0 * corner_normal[row, 0, 1] + bw1 * corner_normal[row, 1, 1] + bw2 * corner_normal[row, 2, 1]
                h2 = bw0 * corner_normal[row, 0, 2] + bw1 * corner_normal[row, 1, 2] + bw2 * corner_normal[row, 2, 2]
                inv = 1.0 / math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
                h0, h1, h2 = h0 * inv, h1 * inv, h2 * inv
                if flip:
                    h0, h1, h2 = -h0, -h1, -h2
            xc0 = x[i, 0] + s * u[i, 0]            # receiver event in S
            xc1 = x[i, 1] + s * u[i, 1]
            xc2 = x[i, 2] + s * u[i, 2]
            tc = t[i] + s * ut[i]
            e0 = 0.0
            e1 = 0.0
            e2 = 0.0
            for li in range(nl):
                lf = light_frame[li]
                ml = obj_from_cam[lf]
                q0, q1, q2 = apply3(ml, xc0, xc1, xc2, tc)
                ph0 = q0 - light_pos[li, 0]           # emission -> reception, in S_L
                ph1 = q1 - light_pos[li, 1]
                ph2 = q2 - light_pos[li, 2]
                if lf == f:
                    l0 = light_pos[li, 0] - p0
                    l1 = light_pos[li, 1] - p1
                    l2 = light_pos[li, 2] - p2
                else:
                    dist = math.sqrt(ph0 * ph0 + ph1 * ph1 + ph2 * ph2)
                    pht = dist / c
                    mc = cam_from_obj[lf]              # S_L -> S, then S -> S_f
                    a0, a1, a2 = apply3(mc, ph0, ph1, ph2, pht)
                    at = ph0 * mc[3, 0] + ph1 * mc[3, 1] + ph2 * mc[3, 2] + pht * mc[3, 3]
                    l0, l1, l2 = apply3(m, a0, a1, a2, at)
                    l0, l1, l2 = -l0, -l1, -l2
                r2 = l0 * l0 + l1 * l1 + l2 * l2
                cos_in = (h0 * l0 + h1 * l1 + h2 * l2) / math.sqrt(r2)
                wl = cos_in / r2 if cos_in > 0.0 else 0.0
                if smooth and not g0 * l0 + g1 * l1 + g2 * l2 > 0.0:
                    wl = 0.0                    # behind the triangle's own plane
                if not math.isfinite(wl):
                    wl = 0.0
                e0 += wl * light_rgb[li, 0]
                e1 += wl * light_rgb[li, 1]
                e2 += wl * light_rgb[li, 2]
            c0 = c0 * (ambient + e0)
            c1 = c1 * (ambient + e1)
            c2 = c2 * (ambient + e2)
        dk = diffuse[k]
        out_rgb[i, 0] = w0 * dk * c0
        out_rgb[i, 1] = w1 * dk * c1
        out_rgb[i, 2] = w2 * dk * c2
        out_ok[i] = True

@njit(**_JIT)
def scatter_add(rgb, pixel, values):
    """rgb[pixel[i]] += values[i] for i in order; rgb (P, 3), values (M, 3)."""
    for i in range(pixel.shape[0]):
        p = pixel[i]
        rgb[p, 0] += values[i, 0]
        rgb[p, 1] += values[i, 1]
        rgb[p, 2] += values[i, 2]

@njit(**_JIT)
def doppler_channel(ch_tri, frame_of_tri, betas, gammas, width, height, th, aspect,
                    fwd, right, up, out, first, stop):
    """D (P,) of the first surface through each pixel centre, 1 / (gamma (1 + d.beta)),
    for pixels first .. stop - 1."""
    for pix in range(first, stop):
        k = ch_tri[pix]
        if k < 0:
            out[pix] = 0.0
            continue
        f = frame_of_tri[k]
        yy = pix // width
        xs = pix - yy * width + 0.5
        ys = yy + 0.5
        d0, d1, d2 = pixel_direction(xs, ys, width, height, th, aspect, fwd, right, up)
        db = d0 * betas[f, 0] + d1 * betas[f, 1] + d2 * betas[f, 2]
        out[pix] = 1.0 / (gammas[f] * (1.0 + db))


@njit(**_JIT)
def image_channels(ch_lam, ch_tri, rgb, t_last, c, prim_of_tri, obj_of_tri,
                   rgb_out, t_out, z_out, prim_out, obj_out, first, stop):
    """The Image's planes from the pixel-centre channels, pixels first .. stop - 1: Z = lam
    (inf where nothing), T = t_last - Z / c (-inf), ID and OBJ (2^32 - 1), RGB as float32."""
    for pix in range(first, stop):
        for k in range(3):
            rgb_out[pix, k] = rgb[pix, k]
        tri = ch_tri[pix]
        if tri < 0:
            z_out[pix] = np.inf
            t_out[pix] = -np.inf
            prim_out[pix] = 0xFFFFFFFF
            obj_out[pix] = 0xFFFFFFFF
        else:
            z_out[pix] = ch_lam[pix]
            t_out[pix] = t_last - ch_lam[pix] / c
            prim_out[pix] = prim_of_tri[tri]
            obj_out[pix] = obj_of_tri[tri]


_WARM = {"done": False, "seconds": 0.0}


def warm_up() -> float:
    """Compile (or load from the on-disk cache) every kernel once, on tiny inputs; returns the
    seconds it took (0 after the first call). Reported apart from frame time."""
    if _WARM["done"]:
        return 0.0
    t0 = time.perf_counter()
    i8 = np.int64
    m = np.eye(4)
    x = np.zeros((1, 3)); u = np.ones((1, 3)); t = np.zeros(1); ut = -np.ones(1)
    lo, hi = -np.ones(3), np.ones(3)
    org = np.zeros((1, 3), np.float32); dirn = np.zeros((1, 3), np.float32)
    tfar = np.zeros(1, np.float32); idx = np.zeros(1, i8)
    frame_queries(m, x, t, u, ut, np.full(1, np.inf), np.zeros(0), 0.0, lo, hi,
                  org, dirn, tfar, idx)
    frame_queries(m, x, t, u, ut, np.full(1, np.inf), np.ones(1), 0.1, lo, hi,
                  org, dirn, tfar, idx)
    take_hits(np.zeros(1, np.int32), idx, 1, np.zeros(1, i8), np.zeros((1, 3)),
              np.ones((1, 3)), m, x, t, u, ut, np.full(1, np.inf), np.zeros(1, i8))
    out = np.zeros((1, 3))
    basis3 = np.zeros(3)
    camera_rays(np.zeros(0), np.zeros(0), 0, True, 1, 1, 1.0, 1.0, basis3 + 1, basis3, basis3,
                basis3, 0.0, -1.0, 1.0, np.zeros((1, 3)), np.zeros(1), np.zeros((1, 3)),
                np.zeros(1), np.zeros((1, 3)), np.zeros(1, i8))
    shade_simple(x, t, u, ut, np.ones((1, 3)), np.ones(1), np.zeros(1, i8), np.zeros(1, i8),
                 np.ones(1, np.bool_), np.ones((1, 3)), np.zeros(0, i8), np.zeros((0, 3, 3)),
                 np.zeros((0, 3, 3)), np.zeros(0, np.bool_), np.zeros((0, 3, 2)), np.zeros((0, 3)),
                 np.zeros(0, i8), np.zeros((1, 3)), np.zeros((1, 3), i8), np.ones((1, 3)), np.ones(1),
                 np.eye(4)[None].copy(), np.eye(4)[None].copy(), True, 0.0, np.zeros(3), np.zeros(1, i8),
                 np.zeros((1, 3)), np.ones((1, 3)), 1.0, out, np.zeros(1, np.bool_))
    scatter_add(np.zeros((1, 3)), np.zeros(1, i8), out)
    doppler_channel(np.zeros(1, i8), np.zeros(1, i8), np.zeros((1, 3)), np.ones(1), 1, 1,
                    1.0, 1.0, basis3 + 1, basis3, basis3, np.zeros(1, np.float32), 0, 1)
    f4, u4 = np.zeros(1, np.float32), np.zeros(1, np.uint32)
    image_channels(np.ones(1), np.zeros(1, i8), np.zeros((1, 3)), 0.0, 1.0, u4, u4,
                   np.zeros((1, 3), np.float32), f4, f4.copy(), u4.copy(), u4.copy(), 0, 1)
    _WARM["done"] = True
    _WARM["seconds"] = time.perf_counter() - t0
    return _WARM["seconds"]
