"""`vat`: a vision-audio-tactile object set for cross-modal retrieval (a stand-in for
ObjectFolder 2.0, which cannot be downloaded here).

Every object is a shape (a union of boxes, cylinders and ellipsoids from seven families, in
several proportions), a size (largest extent 10-35 cm) and a material (wood, steel, plastic,
glass, ceramic, rubber: density, Young's modulus, Poisson ratio, loss factor, colour and
surface texture, each jittered per object). Each sample is one (view, strike, contact) triple:

- vision (3, 64, 64): MuJoCo render from a random viewpoint (azimuth, elevation, distance)
  under a random directional light, the object resting on a floor;
- audio (32, 32): log-mel spectrogram (32 frames x 32 mel bands, dB) of the impact sound at a
  random surface point, by modal synthesis (see `modal.py`): mode frequencies
  f_k = omega_hat_k sqrt(E / rho) / (2 pi L) from a finite-element modal analysis of the shape,
  amplitudes = the mode shapes at the strike point projected on the surface normal (so the
  strike position changes the spectrum) times the spectrum of the half-sine contact force
  (Hertz contact time ~ E^(-2/5): soft materials excite fewer high modes), decay
  d_k = alpha / 2 + eta omega_k / 2 (a small support/air term and the material loss factor
  eta), modes above 0.45 of the sample rate dropped; plus the contact click (the force pulse's
  derivative, at -26 dB; small stiff solids ring above 20 kHz and are heard by it alone), a
  random strike strength (+-6 dB) and a -70 dB noise floor. STFT by scipy.signal;
- tactile (1, 32, 32): the height map (mm) a GelSight-like pad (24 mm square, 0.75 mm per pixel)
  records when pressed along the surface normal at a random surface point: the surface, with
  the material's micro-texture, is ray cast against the pad plane; the pad is pressed 0.8 mm
  past its first contact (position control, as a robot presses a GelSight to a set depth) and
  the gel takes the surface's shape where it is indented (an elastic-foundation model of the
  gel, Johnson, "Contact Mechanics", 1985, ch. 5.9), blurred by the elastomer (Gaussian,
  0.7 px). Flat faces give uniform imprints; edges, ridges; curved faces, discs whose size
  grows with the radius of curvature.

Targets: object (group: retrieval relevance, and the split), material (class, 6), shape
(class, 7 families), size (regression, metres). Splits by object.

Material constants are handbook values (Young's modulus, density, Poisson ratio); loss factors
are the usual orders of magnitude (Cremer, Heckl and Petersson, "Structure-Borne Sound", table
of loss factors: metals 1e-4, glass 1e-3, wood 1e-2, plastics 1e-2, rubber 1e-1).
"""
import mujoco
import numpy as np
import scipy.ndimage as ndi
import scipy.signal as sig

from . import modal
from .modal import Primitive

# name: (density kg/m3, Young's modulus Pa, Poisson, loss factor, rgb, texture amplitude m,
#        texture correlation length px, texture kind, specular, alpha)
MATERIALS = {
    "wood": (700, 11e9, 0.30, 1.5e-2, (0.55, 0.36, 0.18), 40e-6, 1.0, "grain", 0.1, 1.0),
    "steel": (7850, 200e9, 0.29, 3e-4, (0.62, 0.64, 0.67), 3e-6, 0.6, "scratch", 0.9, 1.0),
    "plastic": (1050, 2.3e9, 0.35, 2e-2, None, 10e-6, 1.0, "stipple", 0.4, 1.0),
    "glass": (2500, 70e9, 0.22, 1e-3, (0.70, 0.85, 0.88), 0.5e-6, 2.0, "stipple", 0.9, 0.55),
    "ceramic": (2400, 90e9, 0.22, 2e-3, (0.92, 0.90, 0.84), 2e-6, 2.0, "stipple", 0.6, 1.0),
    "rubber": (1100, 5e6, 0.45, 0.3, (0.12, 0.12, 0.13), 40e-6, 1.5, "stipple", 0.0, 1.0),
}
MATERIAL_NAMES = list(MATERIALS)
PLASTIC_COLOURS = [(0.85, 0.15, 0.12), (0.12, 0.35, 0.85), (0.95, 0.78, 0.1), (0.15, 0.65, 0.25),
                   (0.95, 0.95, 0.95)]

# Shape families: proportion variants as unions of primitives (largest extent 1, every part
# at least 0.2 thick so the 10-voxel modal grid resolves it).
SHAPES = {
    "box": [
        (Primitive("box", (0.5, 0.5, 0.5)),),
        (Primitive("box", (0.5, 0.3, 0.2)),),
        (Primitive("box", (0.5, 0.12, 0.12)),),
        (Primitive("box", (0.5, 0.5, 0.12)),),
    ],
    "cylinder": [
        (Primitive("cylinder", (0.3, 0.5)),),
        (Primitive("cylinder", (0.12, 0.5)),),
        (Primitive("cylinder", (0.5, 0.12)),),
        (Primitive("cylinder", (0.5, 0.3)),),
    ],
    "sphere": [
        (Primitive("ellipsoid", (0.5, 0.5, 0.5)),),
        (Primitive("ellipsoid", (0.5, 0.35, 0.3)),),
    ],
    "bottle": [
        (Primitive("cylinder", (0.22, 0.3), (0, 0, -0.2)), Primitive("cylinder", (0.1, 0.21, ), (0, 0, 0.29))),
    ],
    "dumbbell": [
        (Primitive("cylinder", (0.1, 0.32)), Primitive("ellipsoid", (0.2, 0.2, 0.2), (0, 0, 0.3)),
         Primitive("ellipsoid", (0.2, 0.2, 0.2), (0, 0, -0.3))),
    ],
    "bracket": [
        (Primitive("box", (0.5, 0.2, 0.1), (0, 0, -0.4)), Primitive("box", (0.1, 0.2, 0.5), (-0.4, 0, 0))),
    ],
    "mallet": [
        (Primitive("cylinder", (0.1, 0.4), (0, 0, -0.1)), Primitive("box", (0.3, 0.13, 0.11), (0, 0, 0.39))),
    ],
}
SHAPE_NAMES = list(SHAPES)
MAX_PARTS = 3
VIEWS_PER_OBJECT = 4
IMAGE = 64

SAMPLE_RATE = 44100
N_FFT = 1024
HOP = 512
FRAMES = 32
MELS = 32
F_MIN, F_MAX = 50.0, 20000.0
CLIP = N_FFT + HOP * (FRAMES - 1)

PAD_MM = 24.0
PAD_PX = 32
PRESS_MM = 0.8


def mel_filterbank(n_mels=MELS, n_fft=N_FFT, sr=SAMPLE_RATE, fmin=F_MIN, fmax=F_MAX):
    """Triangular filters equally spaced on the HTK mel scale, unit area (Slaney-style)."""
    mel = lambda f: 2595.0 * np.log10(1.0 + f / 700.0)  # noqa: E731
    hz = lambda m: 700.0 * (10 ** (m / 2595.0) - 1.0)  # noqa: E731
    edges = hz(np.linspace(mel(fmin), mel(fmax), n_mels + 2))
    freqs = np.fft.rfftfreq(n_fft, 1.0 / sr)
    fb = np.zeros((n_mels, len(freqs)))
    for i in range(n_mels):
        lo, c, hi = edges[i], edges[i + 1], edges[i + 2]
        up = (freqs - lo) / (c - lo)
        down = (hi - freqs) / (hi - c)
        fb[i] = np.maximum(0, np.minimum(up, down)) * 2.0 / (hi - lo)
    return fb


MEL_FB = mel_filterbank()
STFT = sig.ShortTimeFFT(sig.windows.hann(N_FFT, sym=False), hop=HOP, fs=SAMPLE_RATE)


class Obj:
    """One object: shape family and variant, size L (m), material name and its jittered
    constants, colour, and a seed for its surface texture."""

    def __init__(self, rng):
        self.shape = SHAPE_NAMES[rng.integers(len(SHAPE_NAMES))]
        self.variant = int(rng.integers(len(SHAPES[self.shape])))
        self.size = float(np.exp(rng.uniform(np.log(0.1), np.log(0.35))))
        self.material = MATERIAL_NAMES[rng.integers(len(MATERIAL_NAMES))]
        rho, e, nu, eta, rgb, tex_amp, tex_len, tex_kind, _, alpha = MATERIALS[self.material]
        jitter = lambda s: float(np.exp(rng.normal(0.0, s)))  # noqa: E731
        self.density = rho * jitter(0.05)
        self.young = e * jitter(0.1)
        self.nu = nu
        self.eta = eta * jitter(0.2)
        if rgb is None:
            rgb = PLASTIC_COLOURS[rng.integers(len(PLASTIC_COLOURS))]
        self.rgb = np.clip(np.asarray(rgb) * rng.uniform(0.85, 1.15, 3), 0, 1)
        self.alpha = alpha  # the specular of the material is set in the scene's XML
        self.tex = (tex_amp, tex_len, tex_kind, int(rng.integers(1 << 31)))
        self.prims = tuple(p.scaled(self.size) for p in SHAPES[self.shape][self.variant])

    def modes(self):
        key = (self.shape, self.variant)
        return modal.modes(key, SHAPES[self.shape][self.variant], self.nu, resolution=10)

    def frequencies(self):
        """Mode frequencies in Hz."""
        c = np.sqrt(self.young / self.density)
        return self.modes().omega * c / (2 * np.pi * self.size)


def contact_time(obj):
    """Duration (s) of the strike's half-sine force pulse: Hertz contact time scales as
    E*^(-2/5) (Johnson 1985, ch. 11), anchored at 30 us for a steel striker on steel."""
    return 30e-6 * (200e9 / obj.young) ** 0.4


def pulse_spectrum(f, tau):
    """|F(f)| / F(0) of a half-sine force pulse of duration tau."""
    x = 2 * f * tau
    den = 1 - x * x
    safe = np.where(np.abs(den) < 1e-6, 1.0, den)
    return np.abs(np.where(np.abs(den) < 1e-6, np.pi / 4, np.cos(np.pi * x / 2) / safe))


def impact_sound(obj, rng, node=None, gain=None):
    """Waveform of a strike at surface node `node` (random if None): the modes, weighted by the
    mode shapes at the node and by the force pulse's spectrum, plus the contact click (the
    pulse's derivative: rigid-body acceleration noise, at -26 dB)."""
    m = obj.modes()
    if node is None:
        node = int(rng.integers(len(m.nodes)))
    excitation = m.shapes[:, node, :] @ m.normals[node]
    f = obj.frequencies()
    tau = contact_time(obj)
    omega = 2 * np.pi * f
    decay = 2.0 + obj.eta * omega / 2
    keep = f < 0.45 * SAMPLE_RATE
    t = np.arange(CLIP) / SAMPLE_RATE
    amp = excitation / np.max(np.abs(excitation) + 1e-12) * pulse_spectrum(f, tau)
    amp, decay, omega = amp[keep], decay[keep], omega[keep]
    wave = (amp[:, None] * np.exp(-decay[:, None] * t) * np.sin(omega[:, None] * t)).sum(0)
    wave += 0.05 * np.where(t < tau, np.cos(np.pi * t / tau), 0.0)
    if gain is None:
        gain = 10 ** (rng.uniform(-6, 6) / 20)
    return gain * wave + 10 ** (-70 / 20) * rng.standard_normal(CLIP)


def log_mel(wave):
    """(FRAMES, MELS) log-mel power in dB."""
    spec = np.abs(STFT.stft(wave, p0=0, p1=FRAMES)) ** 2
    return (10 * np.log10(MEL_FB @ spec + 1e-12)).T


def dominant_frequency(obj, rng):
    """Peak of the impact spectrum (Hz), for sanity checks."""
    wave = impact_sound(obj, rng, gain=1.0)
    # No taper: the sound starts at full strength at t = 0.
    spec = np.abs(np.fft.rfft(wave, 4 * len(wave)))
    return float(np.fft.rfftfreq(4 * len(wave), 1 / SAMPLE_RATE)[np.argmax(spec)])


def texture(obj, rng_px):
    """Micro-texture (m) on the pad grid, object-specific (grain direction, phase)."""
    amp, length, kind, seed = obj.tex
    r = np.random.default_rng([seed, rng_px])
    if kind == "grain":
        theta = np.random.default_rng(seed).uniform(0, np.pi)
        u = np.arange(PAD_PX)
        x, y = np.meshgrid(u, u, indexing="ij")
        s = x * np.cos(theta) + y * np.sin(theta)
        wobble = 0.6 * np.sin(2 * np.pi * (x * np.sin(theta) - y * np.cos(theta)) / 17 + r.uniform(0, 6.3))
        return amp * np.sin(2 * np.pi * s / 2.3 + wobble + r.uniform(0, 6.3))
    noise = r.standard_normal((PAD_PX, PAD_PX))
    if kind == "scratch":
        f = ndi.gaussian_filter(noise, (length * 6, length))
        f = ndi.rotate(f, np.random.default_rng(seed).uniform(0, 180), reshape=False, mode="wrap")
    else:
        f = ndi.gaussian_filter(noise, length)
    return amp * f / (f.std() + 1e-12)


def tactile(obj, point, normal, rng, spin=None):
    """(PAD_PX, PAD_PX) height map (mm) of the pad pressed at `point` along -`normal`, or None
    where the pad cannot get there (another part of the object stands in its way, as in the
    inner corner of a bracket)."""
    n = normal / np.linalg.norm(normal)
    # The probe is held upright: the pad's first axis follows the object's vertical (its x
    # axis on top and bottom faces), turned by a small random roll.
    up = np.array([0, 0, 1.0]) if abs(n[2]) < 0.95 else np.array([1.0, 0, 0])
    t1 = up - (up @ n) * n
    t1 /= np.linalg.norm(t1)
    t2 = np.cross(n, t1)
    if spin is None:
        spin = rng.normal(0, np.radians(10))
    t1, t2 = np.cos(spin) * t1 + np.sin(spin) * t2, -np.sin(spin) * t1 + np.cos(spin) * t2
    px = (np.arange(PAD_PX) - (PAD_PX - 1) / 2) * PAD_MM / PAD_PX * 1e-3
    u, v = np.meshgrid(px, px, indexing="ij")
    lift = 0.05 * obj.size
    origins = point + lift * n + u.reshape(-1, 1) * t1 + v.reshape(-1, 1) * t2
    if any(p.inside(origins).any() for p in obj.prims):
        return None
    dirs = np.broadcast_to(-n, origins.shape)
    gap = modal.ray_union(obj.prims, origins, dirs).reshape(PAD_PX, PAD_PX) - lift
    gap = gap - texture(obj, int(rng.integers(1 << 31)))
    gap_mm = np.where(np.isfinite(gap), gap * 1e3, np.inf)
    # Position control: the pad moves PRESS_MM past its first contact.
    depth = np.maximum(0.0, np.min(gap_mm) + PRESS_MM - gap_mm)
    return ndi.gaussian_filter(depth, 0.7)


def surface_point(obj, rng):
    """A random surface point (object frame) and its outward normal, by rays toward the
    centre; the normal from two neighbouring rays."""
    centre = np.mean([p.pos for p in obj.prims], axis=0)
    while True:
        d = rng.standard_normal(3)
        d /= np.linalg.norm(d)
        a = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
        e1 = np.cross(d, a)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        eps = 1e-3 * obj.size
        start = centre + 2 * obj.size * d
        origins = np.stack([start, start + eps * e1, start + eps * e2])
        t = modal.ray_union(obj.prims, origins, np.broadcast_to(-d, (3, 3)))
        if np.all(np.isfinite(t)):
            p = origins - t[:, None] * d
            n = np.cross(p[1] - p[0], p[2] - p[0])
            if np.linalg.norm(n) > 1e-12:
                n /= np.linalg.norm(n)
                return p[0], (n if n @ d > 0 else -n)


def contact(obj, rng):
    """The imprint at a random surface point the pad can reach."""
    for _ in range(100):
        p, n = surface_point(obj, rng)
        imprint = tactile(obj, p, n, rng)
        if imprint is not None:
            return imprint
    raise RuntimeError(f"no reachable contact on {obj.shape} variant {obj.variant}")


def scene_xml():
    mats = "".join(
        f'<texture name="t_{k}" type="2d" builtin="flat" rgb1="1 1 1" rgb2="0.75 0.75 0.75" '
        f'mark="random" random="{0.25 if k in ("wood", "rubber") else 0.03}" width="64" height="64"/>'
        f'<material name="m_{k}" texture="t_{k}" texrepeat="3 3" specular="{v[8]}" shininess="0.5"/>'
        for k, v in MATERIALS.items())
    geoms = "".join(f'<geom name="part{i}" type="box" size="0.01 0.01 0.01" pos="0 0 -5" '
                    f'material="m_wood" contype="0" conaffinity="0"/>' for i in range(MAX_PARTS))
    return f"""<mujoco model="vat">
  <visual><quality shadowsize="0" offsamples="0"/><global offwidth="{IMAGE}" offheight="{IMAGE}"/>
    <headlight ambient="0.25 0.25 0.25" diffuse="0.2 0.2 0.2"/></visual>
  <asset>{mats}<texture name="grid" type="2d" builtin="checker" rgb1="0.42 0.42 0.45" rgb2="0.5 0.5 0.53"
      width="64" height="64"/><material name="floor" texture="grid" texrepeat="4 4"/></asset>
  <worldbody>
    <light name="sun" directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.7 0.7 0.7"/>
    <geom name="floor" type="plane" size="3 3 0.05" material="floor" contype="0" conaffinity="0"/>
    <body name="object" pos="0 0 0">{geoms}</body>
  </worldbody>
</mujoco>"""


class Scene:
    """One MuJoCo model whose three parts are re-shaped for each object."""

    def __init__(self):
        self.model = mujoco.MjModel.from_xml_string(scene_xml())
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, IMAGE, IMAGE)
        self.parts = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"part{i}")
                      for i in range(MAX_PARTS)]
        self.light = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
        self.mat = {k: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, f"m_{k}") for k in MATERIALS}
        self.camera = mujoco.MjvCamera()

    def set_object(self, obj):
        m = self.model
        types = {"box": mujoco.mjtGeom.mjGEOM_BOX, "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID,
                 "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER}
        lowest = min(p.pos[2] - modal._half_extent(p)[2] for p in obj.prims)
        for i, g in enumerate(self.parts):
            if i < len(obj.prims):
                p = obj.prims[i]
                m.geom_type[g] = types[p.kind]
                size = np.zeros(3)
                size[:len(p.size)] = p.size
                if p.kind == "cylinder":
                    size[2] = 0
                m.geom_size[g] = size
                m.geom_pos[g] = p.pos - [0, 0, lowest]
                m.geom_rbound[g] = np.linalg.norm(modal._half_extent(p))
                m.geom_matid[g] = self.mat[obj.material]
            else:
                m.geom_pos[g] = [0, 0, -5]
        m.mat_rgba[self.mat[obj.material]] = [*obj.rgb, obj.alpha]
        self.height = -lowest

    def render(self, obj, rng):
        m = self.model
        az = rng.uniform(0, 2 * np.pi)
        el = rng.uniform(np.radians(20), np.radians(65))
        m.light_dir[self.light] = -np.array([np.cos(el) * np.cos(az + 1), np.cos(el) * np.sin(az + 1), np.sin(el)])
        m.light_diffuse[self.light] = rng.uniform(0.45, 0.9) * np.ones(3)
        mujoco.mj_forward(m, self.data)
        cam = self.camera
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [0, 0, 0.5 * self.height]
        cam.distance = rng.uniform(0.7, 0.95)
        cam.azimuth = rng.uniform(0, 360)
        cam.elevation = -rng.uniform(15, 60)
        self.renderer.update_scene(self.data, camera=cam)
        return np.transpose(self.renderer.render(), (2, 0, 1)).astype(np.float32) / 255.0

    def close(self):
        self.renderer.close()


def generate(samples, seed, progress=None):
    rng = np.random.default_rng(seed)
    n_obj = max(3, -(-samples // VIEWS_PER_OBJECT))
    scene = Scene()
    out = {k: [] for k in ["vision", "audio", "tactile", "object", "material", "shape", "size"]}
    for o in range(n_obj):
        obj = Obj(rng)
        scene.set_object(obj)
        for _ in range(VIEWS_PER_OBJECT):
            out["vision"].append(scene.render(obj, rng))
            out["audio"].append(log_mel(impact_sound(obj, rng)))
            out["tactile"].append(contact(obj, rng)[None])
            out["object"].append(o)
            out["material"].append(MATERIAL_NAMES.index(obj.material))
            out["shape"].append(SHAPE_NAMES.index(obj.shape))
            out["size"].append([obj.size])
        if progress:
            progress(VIEWS_PER_OBJECT)
    scene.close()
    arrays = {k: np.asarray(v) for k, v in out.items()}
    modalities = [("vision", "image", (3, IMAGE, IMAGE)), ("audio", "series", (FRAMES, MELS)),
                  ("tactile", "image", (1, PAD_PX, PAD_PX))]
    targets = [("object", "group", (), None), ("material", "class", (), len(MATERIAL_NAMES)),
               ("shape", "class", (), len(SHAPE_NAMES)), ("size", "regression", (1,), None)]
    params = {"samples": samples, "objects": n_obj, "samples_per_object": VIEWS_PER_OBJECT,
              "materials": MATERIAL_NAMES, "shapes": SHAPE_NAMES, "sample_rate": SAMPLE_RATE,
              "n_fft": N_FFT, "hop": HOP, "mels": MELS, "pad_mm": PAD_MM}
    return modalities, targets, arrays, params
