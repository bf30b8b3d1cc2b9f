"""Spectra for the relativistic Doppler and searchlight effects (docs/doppler.md).

Every spectrum here is an analytic function of wavelength, defined at every wavelength, so
that it can be evaluated at D * lambda for any Doppler factor D:

- lights: Planck's law (``blackbody = T``), or an RGB colour upsampled to
  ``sigmoid-polynomial(lambda) * white(lambda)``;
- the white illuminant ``white(lambda)``: a 6504 K Planck spectrum times a smooth
  sigmoid-polynomial correction, so that its colour is exactly the Rec.709 white, RGB (1, 1, 1);
- surface reflectances: Jakob & Hanika (2019) sigmoid polynomials
  ``rho(lambda) = s(c0 lambda^2 + c1 lambda + c2)``, ``s(x) = 1/2 + x / (2 sqrt(1 + x^2))``,
  fitted with colour-science (``colour.recovery.find_coefficients_Jakob2019``) and polished
  with a few Newton steps so that ``RGB[rho * white]`` equals the material colour.

Colour: CIE 1931 2-degree observer on colour-science's default shape, 360-780 nm at 1 nm
(N = 421 samples: the range colour.sd_to_XYZ integrates by default, as lights.blackbody_rgb),
``XYZ[S] = sum(cmf * S) / sum(ybar)`` (a constant spectrum 1 has Y = 1), and linear Rec.709
from XYZ with colour-science's sRGB matrix (the same route as ``tbuffer.lights.blackbody_rgb``).

Kernels never evaluate spectra: ``build_doppler_tables`` precomputes, per (material, light
spectrum) pair, ``log XYZ`` of the Doppler-shifted reflected spectrum on a grid of ln D
(cl/tb_spectral.h interpolates it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

WAVELENGTHS = np.arange(360.0, 781.0, 1.0)      # nm: colour-science's default shape
WHITE_KEY = ("rgb", (1.0, 1.0, 1.0))            # light-spectrum key of white()
WHITE_KELVIN = 6504.0                            # base of the white illuminant (D65's CCT)
PLANCK_C2_NM_K = 0.014388 * 1e9                  # second radiation constant, nm K (colour's)
PLANCK_C1 = 3.741771e-16                         # first radiation constant, W m^2 (colour's)
TABLE1_NODES = 1025                              # ln D samples, same-frame table
TABLE2_NODES = 193                               # per axis, cross-frame table (reduced if large)
TABLE2_BUDGET_BYTES = 48 * 2**20                 # all cross-frame tables together
RAPIDITY_STEP = 0.125                            # ln D ranges are rounded up to this


# ----------------------------------------------------------------------------- colorimetry

@lru_cache(maxsize=1)
def colour_version() -> str:
    """colour-science's version, read without importing it: `import colour` costs ~2
    CPU-seconds (it loads matplotlib for colour.plotting), so its data this package uses
    are kept on disk under this version (colour_data, lights.blackbody_rgb)."""
    from importlib.metadata import version
    return version("colour-science")


def colour_data(name: str, compute) -> np.ndarray:
    """The float64 array compute() gives from colour-science, kept in colour_data.json in
    tbuffer's cache folder (tbuffer/cache.py) exactly (float.hex) under colour-science's
    and numpy's versions: a later process gets the same bits without importing colour."""
    from .cache import JsonStore
    store = JsonStore("colour_data")
    key = f"{colour_version()} {np.__version__} {name}"
    hit = store.get(key)
    if isinstance(hit, dict):
        try:
            return np.array([float.fromhex(h) for h in hit["values"]],
                            np.float64).reshape(hit["shape"])
        except (KeyError, TypeError, ValueError):
            pass                                   # a damaged entry: computed again
    values = np.asarray(compute(), np.float64)
    store.put(key, {"shape": list(values.shape),
                    "values": [float(v).hex() for v in values.ravel()]})
    return values


@lru_cache(maxsize=1)
def cmfs() -> np.ndarray:
    """(N, 3) float64 CIE 1931 2-degree colour matching functions at WAVELENGTHS."""
    def compute():
        import colour
        shape = colour.SpectralShape(WAVELENGTHS[0], WAVELENGTHS[-1], 1)
        return colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape).values
    return colour_data("cmfs CIE 1931 2 Degree 360-780 nm", compute)


@lru_cache(maxsize=1)
def xyz_to_rgb_matrix() -> np.ndarray:
    """(3, 3) XYZ -> linear Rec.709 (colour-science's sRGB matrix, as in lights.blackbody_rgb)."""
    def compute():
        import colour
        return colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB
    return colour_data("sRGB matrix_XYZ_to_RGB", compute)


def rgb_to_xyz(rgb) -> np.ndarray:
    """Linear Rec.709 (..., 3) -> XYZ with the exact inverse of xyz_to_rgb_matrix()."""
    return np.asarray(rgb, np.float64) @ np.linalg.inv(xyz_to_rgb_matrix()).T


def xyz_of(spectrum) -> np.ndarray:
    """XYZ (..., 3) of spectra (..., N) sampled at WAVELENGTHS; a constant 1 has Y = 1."""
    c = cmfs()
    return np.asarray(spectrum, np.float64) @ c / c[:, 1].sum()


def rgb_of(spectrum) -> np.ndarray:
    """Linear Rec.709 (..., 3) of spectra (..., N) sampled at WAVELENGTHS."""
    return xyz_of(spectrum) @ xyz_to_rgb_matrix().T


# ----------------------------------------------------------------------------- spectra

def log_planck(wavelength_nm, kelvin: float) -> np.ndarray:
    """ln of Planck's spectral radiance (W sr^-1 m^-3, colour-science's planck_law units)
    at any wavelength (nm); stays finite where the radiance itself under/overflows."""
    lam = np.asarray(wavelength_nm, np.float64)
    if lam.ndim == 0:
        return log_planck(lam[None], kelvin)[0]
    x = PLANCK_C2_NM_K / (lam * kelvin)
    # ln(expm1(x)) without overflow: x + ln(1 - e^-x) for large x. Each branch only on its
    # own wavelengths (the same bits as both everywhere and a choice: ~20% less time, as
    # the Doppler tables and the tracer's per-hit spectra evaluate this on large grids).
    big = x > 30.0
    if big.any():
        log_expm1 = np.empty_like(x)
        small = ~big
        log_expm1[small] = np.log(np.expm1(np.minimum(x[small], 30.0)))
        x_big = x[big]
        log_expm1[big] = x_big + np.log1p(-np.exp(-np.minimum(x_big, 700.0)))
    else:
        log_expm1 = np.log(np.expm1(np.minimum(x, 30.0)))
    return math.log(PLANCK_C1 / math.pi) - 5.0 * np.log(lam * 1e-9) - log_expm1


def log_sigmoid_polynomial(coefficients, wavelength_nm) -> np.ndarray:
    """ln rho(lambda) of the Jakob-Hanika model, coefficients (c0, c1, c2) in nm units.

    rho = 1/2 + U / (2 sqrt(1 + U^2)), U = c0 lambda^2 + c1 lambda + c2, evaluated without
    cancellation for large negative U (far outside the visible band)."""
    lam = np.asarray(wavelength_nm, np.float64)
    if lam.ndim == 0:
        return log_sigmoid_polynomial(coefficients, lam[None])[0]
    c0, c1, c2 = (float(c) for c in coefficients)
    u = (c0 * lam + c1) * lam + c2
    with np.errstate(over="ignore"):             # (the tables depend on these bits: sqrt,
        root = np.sqrt(1.0 + u * u)              # and hypot only where u^2 overflows)
    far = ~np.isfinite(root)
    if far.any():
        root[far] = np.hypot(1.0, u[far])
    # u >= 0: ln(1/2 + u / 2 root); u < 0: -ln(2 root (root - u)), the same value without
    # cancellation. One log of the branch each wavelength takes (np.where would evaluate
    # both everywhere, and the other's argument can reach 0: log(0) warns).
    pos = u >= 0.0
    twice = 2.0 * root
    out = np.log(np.where(pos, 0.5 + u / twice, twice * (root - u)))
    np.negative(out, out=out, where=~pos)
    return out


def sigmoid_polynomial(coefficients, wavelength_nm) -> np.ndarray:
    return np.exp(log_sigmoid_polynomial(coefficients, wavelength_nm))


@dataclass(frozen=True)
class Spectrum:
    """An analytic spectrum: Planck(kelvin) (if kelvin) times sigmoid-polynomials.

    factors: Jakob-Hanika coefficient triples (nm units) multiplied in; scale: a constant.
    log_at(lambda_nm) evaluates ln S anywhere (an array of wavelengths)."""
    kelvin: float | None = None
    factors: tuple = ()
    log_scale: float = 0.0

    def log_at(self, wavelength_nm) -> np.ndarray:
        lam = np.asarray(wavelength_nm, np.float64)
        out = np.full(lam.shape, self.log_scale)
        if self.kelvin is not None:
            out = out + log_planck(lam, self.kelvin)
        for c in self.factors:
            out = out + log_sigmoid_polynomial(c, lam)
        return out

    def at(self, wavelength_nm) -> np.ndarray:
        return np.exp(self.log_at(wavelength_nm))

    def scaled(self, factor: float) -> "Spectrum":
        return Spectrum(self.kelvin, self.factors, self.log_scale + math.log(factor))

    def times(self, coefficients) -> "Spectrum":
        return Spectrum(self.kelvin, self.factors + (tuple(float(c) for c in coefficients),),
                        self.log_scale)

    def xyz(self) -> np.ndarray:
        return xyz_of(self.at(WAVELENGTHS))

    def normalised(self) -> "Spectrum":
        """The same shape scaled to luminance Y = 1."""
        return self.scaled(1.0 / float(self.xyz()[1]))


# ----------------------------------------------------------------------------- fitting

_X = (WAVELENGTHS - WAVELENGTHS[0]) / (WAVELENGTHS[-1] - WAVELENGTHS[0])   # 0..1


def _dimensionalise(cp) -> tuple:
    """Coefficients in the normalised wavelength x = (lambda - 360)/470 -> nm units."""
    a, b, c = cp
    lo, span = WAVELENGTHS[0], WAVELENGTHS[-1] - WAVELENGTHS[0]
    return (a / span**2, b / span - 2 * a * lo / span**2, a * lo**2 / span**2 - b * lo / span + c)


def _newton_sigmoid(target_xyz, illuminant, cp0, iterations=40):
    """Solve XYZ[s(U(x)) * illuminant] = target for the 3 normalised coefficients.

    Damped Newton with the analytic Jacobian. Returns (cp, max abs residual)."""
    c = cmfs() / cmfs()[:, 1].sum()
    w = illuminant[:, None] * c                                  # (N, 3)
    powers = np.stack([_X**2, _X, np.ones_like(_X)])             # (3, N)
    cp = np.asarray(cp0, np.float64)

    def residual(cp):
        u = cp @ powers
        rho = 0.5 + u / (2.0 * np.sqrt(1.0 + u * u))
        return rho @ w - target_xyz, u

    r, u = residual(cp)
    best = (cp, np.abs(r).max())
    for _ in range(iterations):
        if best[1] < 1e-13:
            break
        drho = 0.5 / (1.0 + u * u) ** 1.5                        # ds/dU
        jac = (powers * drho) @ w                                # (3 coeffs, 3 xyz)
        try:
            step = np.linalg.solve(jac.T, -r)
        except np.linalg.LinAlgError:
            break
        t = 1.0
        while t > 1e-4:
            r_new, u_new = residual(cp + t * step)
            if np.abs(r_new).max() < np.abs(r).max():
                break
            t *= 0.5
        else:
            break
        cp, r, u = cp + t * step, r_new, u_new
        if np.abs(r).max() < best[1]:
            best = (cp, np.abs(r).max())
    return best


def _logit(y: float) -> float:
    """Inverse of s(x) = 1/2 + x / (2 sqrt(1 + x^2))."""
    y = min(max(y, 1e-9), 1.0 - 1e-9)
    m = 2.0 * y - 1.0
    return m / math.sqrt(1.0 - m * m)


def fit_sigmoid(target_rgb) -> tuple[tuple, float]:
    """Jakob-Hanika coefficients (nm units) of a reflectance rho with
    RGB[rho * white()] = target_rgb (components in [0, 1]).

    Grey targets get the exact constant. Otherwise colour-science's
    ``find_coefficients_Jakob2019`` (under the white() illuminant) gives the start, a CIELAB
    error below a hundredth of a JND, and Newton's method polishes it in this module's exact
    metric. Returns (coefficients, max abs RGB error)."""
    target_rgb = np.clip(np.asarray(target_rgb, np.float64), 0.0, 1.0)
    if np.ptp(target_rgb) == 0.0:
        return (0.0, 0.0, _logit(float(target_rgb[0]))), 0.0
    illum = white().at(WAVELENGTHS)
    target_xyz = rgb_to_xyz(target_rgb)
    cp0 = _colour_science_start(tuple(target_xyz), illum)
    cp, _ = _newton_sigmoid(target_xyz, illum, cp0)
    coefficients = tuple(float(c) for c in _dimensionalise(cp))
    err = float(np.abs(rgb_of(sigmoid_polynomial(coefficients, WAVELENGTHS) * illum)
                       - target_rgb).max())
    return coefficients, err


def _colour_science_start(target_xyz: tuple, illum: np.ndarray) -> np.ndarray:
    """Normalised coefficients from colour-science's Jakob 2019 solver under `illum`."""
    import colour
    from colour.recovery import find_coefficients_Jakob2019
    shape = colour.SpectralShape(WAVELENGTHS[0], WAVELENGTHS[-1], 1)
    cmf = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    sd = colour.SpectralDistribution(dict(zip(WAVELENGTHS, illum)), name="white")
    # Jakob's XYZ are relative to the illuminant: sum(rho illum cmf) / sum(illum ybar).
    xyz = np.asarray(target_xyz) / float(xyz_of(illum)[1])
    cp, _ = find_coefficients_Jakob2019(xyz, cmf, sd, dimensionalise=False)
    return np.asarray(cp, np.float64)


@lru_cache(maxsize=1)
def white() -> Spectrum:
    """The white illuminant: RGB[white] = (1, 1, 1), defined at every wavelength.

    A 6504 K Planck spectrum (D65's correlated colour temperature) times a sigmoid-polynomial
    that moves its chromaticity onto the Rec.709 white point. (CIE D65 itself is tabulated
    only in 300-830 nm, too narrow for Doppler shifts.)"""
    planck = Spectrum(kelvin=WHITE_KELVIN).normalised()
    white_xyz = rgb_to_xyz([1.0, 1.0, 1.0])
    cp, res = _newton_sigmoid(0.5 * white_xyz, planck.at(WAVELENGTHS), np.zeros(3))
    if res > 1e-12:
        raise RuntimeError(f"white illuminant fit did not converge ({res:.3g})")
    return planck.times(_dimensionalise(cp)).scaled(2.0)


@lru_cache(maxsize=4096)
def reflectance(rgb: tuple) -> tuple[tuple, float]:
    """Smooth reflectance spectrum of a material colour (3 floats in [0, 1]):
    (Jakob-Hanika coefficients in nm units, max abs RGB error under white()). A fit takes
    0.1-0.3 s, so fits are kept on disk too (reflectances.json in tbuffer's cache folder,
    tbuffer/cache.py), exactly (float.hex), under this module's source and the versions
    of colour-science and numpy: a later process gets the same bits without fitting."""
    store, version, kept = _fit_store()
    key = version + ":" + ",".join(float(v).hex() for v in rgb)
    hit = kept.get(key)
    if isinstance(hit, list) and len(hit) == 4:
        try:
            values = [float.fromhex(h) for h in hit]
            return tuple(values[:3]), values[3]
        except (TypeError, ValueError):
            pass                                   # a damaged entry: fit again
    coefficients, err = fit_sigmoid(rgb)
    kept[key] = [float(c).hex() for c in coefficients] + [float(err).hex()]
    store.put(key, kept[key])
    return coefficients, err


@lru_cache(maxsize=1)
def _fit_store():
    """(the reflectance fits' JsonStore, the version part of its keys, its entries as read
    once a process: a scene's colours are looked up without reading the file each)."""
    import hashlib
    from pathlib import Path
    from .cache import JsonStore
    digest = hashlib.sha256(Path(__file__).read_bytes())
    digest.update(f"{colour_version()} {np.__version__}".encode())
    store = JsonStore("reflectances")
    return store, digest.hexdigest()[:12], store.load()


def reflectance_spectrum(rgb) -> Spectrum:
    return Spectrum(factors=(reflectance(tuple(float(v) for v in rgb))[0],))


@lru_cache(maxsize=4096)
def shape_of(key: tuple) -> Spectrum:
    """Spectral shape of a light key: ("blackbody", T) -> Planck(T) scaled to Y = 1;
    ("rgb", chroma) with max(chroma) = 1 -> white() * reflectance(chroma), whose RGB is chroma."""
    if key[0] == "blackbody":
        return Spectrum(kelvin=key[1]).normalised()
    if np.ptp(key[1]) == 0.0:
        return white()
    return white().times(reflectance(key[1])[0])


def light_spectrum(light) -> tuple[tuple, float]:
    """(shape key, scale k): the light's spectral radiant intensity is k * shape_of(key),
    and RGB[k * shape_of(key)] equals tbuffer.lights.light_rgb(light)."""
    if light.blackbody is not None:
        return ("blackbody", float(light.blackbody)), float(light.intensity[0])
    rgb = np.asarray(light.intensity, np.float64)
    peak = float(rgb.max())
    if peak <= 0.0:
        return WHITE_KEY, 0.0
    chroma = rgb / peak
    return (WHITE_KEY if np.ptp(chroma) == 0.0 else ("rgb", tuple(float(v) for v in chroma))), peak


# ----------------------------------------------------------------------------- tables

def rapidity(beta) -> float:
    """atanh |beta|: the largest |ln D| of a source moving with velocity beta."""
    return float(math.atanh(min(float(np.linalg.norm(beta)), 1.0 - 1e-15)))


def relative_rapidity(beta_a, beta_b) -> float:
    """Rapidity of frame b seen from frame a (acosh of the relative Lorentz factor)."""
    a, b = np.asarray(beta_a, np.float64), np.asarray(beta_b, np.float64)
    ga, gb = 1.0 / math.sqrt(1.0 - a @ a), 1.0 / math.sqrt(1.0 - b @ b)
    return float(math.acosh(max(ga * gb * (1.0 - a @ b), 1.0)))


def _round_up(x: float) -> float:
    return max(RAPIDITY_STEP, math.ceil((x + 1e-9) / RAPIDITY_STEP) * RAPIDITY_STEP)


def _doppler_ranges(scene) -> tuple[float, float | None]:
    """(U, V): |ln D| <= U for every surface seen from the camera, |ln (D D_L)| <= V for
    every light in another frame than the surface it lights (None: there is none). Rounded
    up to RAPIDITY_STEP so that small velocity changes keep the same tables."""
    frame_of = {f.name: f.beta for f in scene.frames}
    object_frames = sorted({o.frame for o in scene.objects} or {scene.frames[0].name})
    u_max = _round_up(max(rapidity(frame_of[f]) for f in object_frames))
    cross = [relative_rapidity(frame_of[o], frame_of[li.frame]) for o in object_frames
             for li in scene.lights if li.frame != o]
    return u_max, (_round_up(u_max + max(cross)) if cross else None)


def doppler_tables_key(scene, extra_colors=None) -> tuple:
    """Changes whenever the tables of build_doppler_tables would change."""
    colors = tuple(tuple(float(v) for v in o.material.color) for o in scene.objects)
    lights = tuple((li.blackbody, tuple(float(v) for v in li.intensity)) for li in scene.lights)
    key = colors, lights, _doppler_ranges(scene)
    if extra_colors is not None and len(extra_colors):
        key += (np.ascontiguousarray(extra_colors, np.float64).tobytes(),)
    return key


@dataclass
class DopplerTables:
    """Everything the Doppler kernel needs, as host arrays. M materials (distinct colours),
    S light spectra (0 is white(), for ambient and flat shading), P = M * S pairs, pair
    index m * S + s; u = ln D (camera Doppler factor), v = ln (D D_L) (D_L: light to surface).

    table1d (P * (n1 + 1) + S * n1, 4) float32, ln XYZ in xyz:
      rows [p (n1 + 1), ... + n1): pair p, ln XYZ[rho(e^u lambda) S(e^u lambda)] at
        u = -U + i 2U/(n1 - 1) (surface lit by lights at rest with it); row p (n1 + 1) + n1:
        the same at rest (u = 0), for the shift-only normalisation;
      rows [P (n1 + 1) + s n1, ... + n1): spectrum s alone, ln XYZ[S(e^v lambda)] at
        v = -V + j 2V/(n1 - 1).
    table2d (P * n2 * n2, 4) float32 (one dummy row when no light is in another frame than a
      surface it lights): pair p, ln XYZ[rho(e^u lambda) S(e^v lambda)] - ln XYZ[S(e^v lambda)]
      at (u_i, v_j) on an n2 x n2 grid, row-major in i. Splitting off the light's own (fast
      varying) term and interpolating it on the fine 1D grid keeps bilinear interpolation of
      the slowly varying remainder accurate (median error ~1e-5, see tests).
    material_of_object (O,) int32; light_rows (L, 2) float64: (scale k, spectrum s) per light;
    material_of_extra (E,) int32: the material of each of build_doppler_tables' extra_colors
    (the textures' palette colours, tbuffer.textures.DopplerPalettes).
    """
    table1d: np.ndarray
    table2d: np.ndarray
    material_of_object: np.ndarray
    light_rows: np.ndarray
    n_spectra: int
    n1: int
    n2: int
    u_max: float
    v_max: float
    info: dict = field(default_factory=dict)
    material_of_extra: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))

    @property
    def light_table_row(self) -> int:
        """First row of the light-alone tables in table1d: P * (n1 + 1)."""
        return len(self.table1d) - self.n_spectra * self.n1

    def lookup(self, material: int, spectrum: int, log_d: float, log_dl: float = 0.0,
               cross_frame: bool | None = None) -> np.ndarray:
        """ln XYZ (3,) of rho(D lambda) S(D D_L lambda) from the tables, interpolated as the
        kernel does (float64 here). For tests and for checking table accuracy."""
        S, n1, n2, U, V = self.n_spectra, self.n1, self.n2, self.u_max, self.v_max
        pair = material * S + spectrum
        cross = (log_dl != 0.0) if cross_frame is None else cross_frame

        def lerp(base, x, n):
            x = min(max(x, 0.0), n - 1.0)
            i = min(int(x), n - 2)
            f = x - i
            return (1 - f) * self.table1d[base + i, :3] + f * self.table1d[base + i + 1, :3]

        if not cross:
            return lerp(pair * (n1 + 1), (log_d + U) * (n1 - 1) / (2 * U), n1)
        v = log_d + log_dl
        light = lerp(self.light_table_row + spectrum * n1, (v + V) * (n1 - 1) / (2 * V), n1)
        x = min(max((log_d + U) * (n2 - 1) / (2 * U), 0.0), n2 - 1.0)
        y = min(max((v + V) * (n2 - 1) / (2 * V), 0.0), n2 - 1.0)
        i, j = min(int(x), n2 - 2), min(int(y), n2 - 2)
        fx, fy = x - i, y - j
        t = self.table2d[pair * n2 * n2:(pair + 1) * n2 * n2, :3].reshape(n2, n2, 3)
        rest = ((1 - fx) * ((1 - fy) * t[i, j] + fy * t[i, j + 1])
                + fx * ((1 - fy) * t[i + 1, j] + fy * t[i + 1, j + 1]))
        return rest + light

    def rest_log_xyz(self, material: int, spectrum: int) -> np.ndarray:
        pair = material * self.n_spectra + spectrum
        return self.table1d[pair * (self.n1 + 1) + self.n1, :3]


def _log_xyz_grid(log_a, log_b) -> np.ndarray:
    """ln XYZ of exp(log_a[i] + log_b[j]) over wavelengths: (I, N), (J, N) -> (I, J, 3).

    Each factor is scaled by its own maximum before exponentiating (a log-sum-exp), so the
    far Wien tail of a strongly shifted Planck spectrum neither underflows nor overflows."""
    ma = log_a.max(axis=1, keepdims=True)
    mb = log_b.max(axis=1, keepdims=True)
    a, b = np.exp(log_a - ma), np.exp(log_b - mb)
    c = cmfs() / cmfs()[:, 1].sum()
    out = np.empty((len(a), len(b), 3))
    for k in range(3):
        out[..., k] = (a * c[:, k]) @ b.T
    return np.log(np.maximum(out, 1e-300)) + ma[:, :, None] + mb.T[:, :, None]


def _log_xyz(log_s) -> np.ndarray:
    """ln XYZ of exp(log_s) for spectra (I, N) -> (I, 3)."""
    return _log_xyz_grid(log_s, np.zeros((1, log_s.shape[-1])))[:, 0]


def log_xyz_shifted(rho: Spectrum, light: Spectrum, doppler: float, doppler_light: float = 1.0,
                    searchlight: bool = True) -> np.ndarray:
    """Direct reference, no table: ln XYZ (3,) of the observed reflected spectrum
    D^5 D_L^5 rho(D lambda) S(D D_L lambda) (searchlight) or rho(D lambda) S(D D_L lambda)
    (before the shift-only luminance normalisation). The tests' reference for the tables."""
    lam = WAVELENGTHS * doppler
    out = _log_xyz((rho.log_at(lam) + light.log_at(lam * doppler_light))[None])[0]
    if searchlight:
        out = out + 5.0 * math.log(doppler * doppler_light)
    return out


def build_doppler_tables(scene, nodes1: int = TABLE1_NODES, nodes2: int = TABLE2_NODES,
                         extra_colors=None) -> DopplerTables:
    """Precompute the Doppler tables of a scene (layout: DopplerTables). extra_colors
    (E, 3): more material colours (the textures' palettes), looked up by material_of_extra."""
    colors = np.array([o.material.color for o in scene.objects], np.float64).reshape(-1, 3)
    extra = (np.zeros((0, 3)) if extra_colors is None
             else np.asarray(extra_colors, np.float64).reshape(-1, 3))
    n_obj = len(colors)
    colors = np.concatenate([colors, extra])
    if len(colors):
        materials, material_of_color = np.unique(colors, axis=0, return_inverse=True)
        material_of_color = np.asarray(material_of_color).ravel()
    else:
        materials, material_of_color = np.full((1, 3), 0.8), np.zeros(0, int)
    material_of_object = material_of_color[:n_obj]
    keys = [WHITE_KEY]
    light_rows = np.zeros((len(scene.lights), 2))
    for i, light in enumerate(scene.lights):
        key, k = light_spectrum(light)
        if key not in keys:
            keys.append(key)
        light_rows[i] = [k, keys.index(key)]
    shapes = [shape_of(k) for k in keys]
    rhos = [reflectance_spectrum(m) for m in materials]
    fit_error = max(reflectance(tuple(float(v) for v in m))[1] for m in materials)
    u_max, v_cross = _doppler_ranges(scene)
    v_max = v_cross if v_cross is not None else u_max
    n1, S = int(nodes1), len(shapes)
    pairs = len(rhos) * S

    def rest_wavelengths(log_d):                       # (n, N): D lambda for each ln D
        return WAVELENGTHS[None, :] * np.exp(log_d)[:, None]

    table1d = np.zeros((pairs * (n1 + 1) + S * n1, 4), np.float32)
    lam_u = rest_wavelengths(np.linspace(-u_max, u_max, n1))
    lam_0 = WAVELENGTHS[None, :]
    log_shape_u = [shape.log_at(lam_u) for shape in shapes]
    log_shape_0 = [shape.log_at(lam_0) for shape in shapes]
    for m, rho in enumerate(rhos):
        log_rho_u, log_rho_0 = rho.log_at(lam_u), rho.log_at(lam_0)
        for s in range(S):
            base = (m * S + s) * (n1 + 1)
            table1d[base:base + n1, :3] = _log_xyz(log_rho_u + log_shape_u[s])
            table1d[base + n1, :3] = _log_xyz(log_rho_0 + log_shape_0[s])[0]
    lam_v = rest_wavelengths(np.linspace(-v_max, v_max, n1))
    for s, shape in enumerate(shapes):
        base = pairs * (n1 + 1) + s * n1
        table1d[base:base + n1, :3] = _log_xyz(shape.log_at(lam_v))

    if v_cross is not None:
        n2 = int(nodes2)
        while n2 > 65 and pairs * n2 * n2 * 16 > TABLE2_BUDGET_BYTES:
            n2 = max(65, (n2 - 1) // 2 + 1)
        lam_uu = rest_wavelengths(np.linspace(-u_max, u_max, n2))
        lam_vv = rest_wavelengths(np.linspace(-v_max, v_max, n2))
        table2d = np.zeros((pairs, n2, n2, 4), np.float32)
        log_rho_uu = [rho.log_at(lam_uu) for rho in rhos]
        for s, shape in enumerate(shapes):
            log_shape_v = shape.log_at(lam_vv)
            light_alone = _log_xyz(log_shape_v)                       # (n2, 3)
            for m in range(len(rhos)):
                table2d[m * S + s, :, :, :3] = (_log_xyz_grid(log_rho_uu[m], log_shape_v)
                                                - light_alone[None])
        table2d = table2d.reshape(-1, 4)
    else:
        n2, table2d = 2, np.zeros((1, 4), np.float32)
    return DopplerTables(
        table1d=table1d, table2d=table2d,
        material_of_object=np.asarray(material_of_object, np.int32).ravel(),
        light_rows=light_rows, n_spectra=S, n1=n1, n2=n2, u_max=u_max, v_max=v_max,
        material_of_extra=np.asarray(material_of_color[n_obj:], np.int32),
        info={"materials": len(rhos), "spectra": S, "ln_d_range": u_max, "ln_ddl_range": v_max,
              "cross_frame": v_cross is not None, "table_bytes": table1d.nbytes + table2d.nbytes,
              "reflectance_fit_error": fit_error})


TABLES_ON_DISK_BYTES = 512 * 2**20       # the Doppler table sets kept on disk, all together


def cached_doppler_tables(scene, extra_colors=None) -> DopplerTables:
    """build_doppler_tables(scene, extra_colors=extra_colors), kept on disk (doppler_tables/
    in tbuffer's cache folder, tbuffer/cache.py) exactly, under doppler_tables_key, this
    module's source and the versions of colour-science and numpy (as the reflectance
    fits): a set takes 0.1-2 s to build, and a later process loads the same bits. Past
    TABLES_ON_DISK_BYTES the least recently used sets are dropped; a file that cannot be
    read is built again, one that cannot be written is no cache."""
    import dataclasses
    import hashlib
    import json
    import os
    import zipfile
    from .cache import cache_dir, write_cache_file
    _, version, _ = _fit_store()
    name = hashlib.sha256(repr((version, doppler_tables_key(scene, extra_colors)))
                          .encode()).hexdigest()[:32]
    folder = cache_dir() / "doppler_tables"
    path = folder / f"{name}.npz"
    names = [f.name for f in dataclasses.fields(DopplerTables)]
    try:
        with np.load(path, allow_pickle=False) as f:
            # (0-d arrays back to Python's int, float and the info's JSON text)
            stored = {n: f[n].item() if f[n].ndim == 0 else f[n] for n in names}
        tables = DopplerTables(**stored | {"info": json.loads(stored["info"])})
        os.utime(path)                             # (recently used)
        return tables
    except (OSError, EOFError, KeyError, ValueError, zipfile.BadZipFile):
        pass                                       # missing or damaged: built again
    tables = build_doppler_tables(scene, extra_colors=extra_colors)
    arrays = {n: getattr(tables, n) for n in names} | {"info": json.dumps(tables.info)}
    if write_cache_file(path, lambda f: np.savez(f, **arrays)):
        try:
            kept = sorted(folder.glob("*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
            total = 0
            for p in kept[1:]:                      # (the newest is kept)
                total += p.stat().st_size
                if total + kept[0].stat().st_size > TABLES_ON_DISK_BYTES:
                    p.unlink(missing_ok=True)
        except OSError:
            pass
    return tables


# ----------------------------------------------------------------------------- direct

# hits integrated at a time by doppler_rgb_direct: a block's (hits, wavelengths) arrays stay
# in the CPU's cache (256: ~30% less CPU than 4096; each row is its own, the same bits)
DIRECT_BLOCK = 256


def doppler_rgb_direct(colors, log_d, ambient: float, terms, searchlight: bool) -> np.ndarray:
    """Reference Doppler shading without tables: the observed spectrum of docs/doppler.md
    section 4, integrated over wavelength at every hit. For raytrace_ref.

    colors (N, 3): material colours; log_d (N,): ln D of each hit seen from the camera;
    ambient: level of the white light at rest with each surface (1 with no terms for flat
    shading); terms: (shape key, scale k, weight (N,) = cos / r^2 x visibility,
    log_dl (N,) = ln D_L) per light. Returns linear Rec.709 (N, 3) float64.
    """
    colors = np.asarray(colors, np.float64).reshape(-1, 3)
    log_d = np.asarray(log_d, np.float64).ravel()
    xyz = np.zeros((len(log_d), 3))
    groups, inverse = np.unique(colors, axis=0, return_inverse=True)
    inverse = np.asarray(inverse).ravel()
    for g, rgb in enumerate(groups):
        rho = reflectance_spectrum(rgb)
        rows_g = np.nonzero(inverse == g)[0]
        sources = ([(white(), ambient, np.ones(len(log_d)), np.zeros(len(log_d)))]
                   if ambient > 0 else [])
        sources += [(shape_of(key), k, np.asarray(w, np.float64), np.asarray(ldl, np.float64))
                    for key, k, w, ldl in terms]
        sources = [(shape, k, weight, log_dl,
                    _log_xyz((rho.log_at(WAVELENGTHS) + shape.log_at(WAVELENGTHS))[None])[0, 1])
                   for shape, k, weight, log_dl in sources
                   if k != 0.0 and np.any(weight[rows_g] > 0.0)]
        for start in range(0, len(rows_g) if sources else 0, DIRECT_BLOCK):
            block = rows_g[start:start + DIRECT_BLOCK]
            lam_block = WAVELENGTHS[None, :] * np.exp(log_d[block])[:, None]      # D lambda
            log_rho_block = rho.log_at(lam_block)          # (the same for every source)
            for shape, k, weight, log_dl, rest_log_y in sources:
                lit = weight[block] > 0.0
                r, lam = block[lit], lam_block[lit]
                if not len(r):
                    continue
                log_s = log_rho_block[lit] + shape.log_at(lam * np.exp(log_dl[r])[:, None])
                lx = _log_xyz(log_s)
                if searchlight:
                    lx = lx + 5.0 * (log_d[r] + log_dl[r])[:, None]
                else:
                    lx = lx - lx[:, 1:2] + rest_log_y
                xyz[r] += (k * weight[r])[:, None] * np.exp(lx)
    return xyz @ xyz_to_rgb_matrix().T
