"""Modal analysis of voxelised solids with trilinear hexahedral finite elements.

A shape is a union of axis-aligned primitives in normalised units (largest extent 1). It is
voxelised on a regular grid; every voxel is one 8-node brick element of linear isotropic
elasticity (the element matrix is the same for all voxels, so it is integrated once). The
free-free generalised eigenproblem K phi = omega^2 M phi (lumped mass) is solved for the
lowest elastic modes by shift-invert Lanczos (scipy's ARPACK), skipping the six rigid-body
modes. Solved with E = rho = 1 and unit length, so a real object of size L, Young's modulus E
and density rho has omega = omega_hat * sqrt(E / rho) / L: one solve per (shape, Poisson ratio).

This is the modal-synthesis pipeline of O'Brien, Shen and Gatchalian, "Synthesizing sounds
from rigid-body simulations" (SCA 2002) and of van den Doel and Pai, "The sounds of physical
shapes" (Presence 7(4), 1998), with voxel bricks in place of tetrahedra.
"""
import functools

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

# Corner offsets of a brick, in the usual hexahedron order.
CORNERS = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0],
                    [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]])


class Primitive:
    """An axis-aligned box, ellipsoid (sphere) or z-axis cylinder, in MuJoCo's size convention
    (box half-sizes, ellipsoid radii, cylinder radius and half-height), centred at `pos`."""

    def __init__(self, kind, size, pos=(0.0, 0.0, 0.0)):
        if kind not in ("box", "ellipsoid", "cylinder"):
            raise ValueError(f"unknown primitive {kind}")
        self.kind = kind
        self.size = np.asarray(size, dtype=float)
        self.pos = np.asarray(pos, dtype=float)

    def scaled(self, s):
        return Primitive(self.kind, self.size * s, self.pos * s)

    def inside(self, x):
        d = x - self.pos
        if self.kind == "box":
            return np.all(np.abs(d) <= self.size, axis=-1)
        if self.kind == "ellipsoid":
            return np.sum((d / self.size) ** 2, axis=-1) <= 1.0
        r, hz = self.size[0], self.size[1]
        return (d[..., 0] ** 2 + d[..., 1] ** 2 <= r * r) & (np.abs(d[..., 2]) <= hz)

    def ray(self, origin, direction):
        """Entry distance of each ray (rows of origin, direction), inf where it misses."""
        o = origin - self.pos
        dr = direction
        inf = np.full(len(o), np.inf)
        if self.kind == "ellipsoid":
            o, dr = o / self.size, dr / self.size
            a = np.sum(dr * dr, 1)
            b = np.sum(o * dr, 1)
            c = np.sum(o * o, 1) - 1.0
            disc = b * b - a * c
            t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
            return np.where((disc >= 0) & (t >= 0), t, inf)
        if self.kind == "box":
            with np.errstate(divide="ignore", invalid="ignore"):
                t1 = (-self.size - o) / dr
                t2 = (self.size - o) / dr
            lo = np.where(np.isnan(t1), -np.inf, np.minimum(t1, t2))
            hi = np.where(np.isnan(t1), np.inf, np.maximum(t1, t2))
            # Axis-parallel rays outside the slab never enter it.
            outside = (dr == 0) & (np.abs(o) > self.size)
            tin, tout = lo.max(1), hi.min(1)
            hit = (tin <= tout) & (tin >= 0) & ~outside.any(1)
            return np.where(hit, tin, inf)
        r, hz = self.size[0], self.size[1]
        best = inf.copy()
        a = dr[:, 0] ** 2 + dr[:, 1] ** 2
        b = o[:, 0] * dr[:, 0] + o[:, 1] * dr[:, 1]
        c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
        disc = b * b - a * c
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-b - np.sqrt(np.maximum(disc, 0.0))) / a
            z = o[:, 2] + t * dr[:, 2]
            side = (a > 0) & (disc >= 0) & (t >= 0) & (np.abs(z) <= hz)
            best = np.where(side, t, best)
            for cap in (-hz, hz):
                tc = (cap - o[:, 2]) / dr[:, 2]
                xy = (o[:, 0] + tc * dr[:, 0]) ** 2 + (o[:, 1] + tc * dr[:, 1]) ** 2
                ok = (dr[:, 2] != 0) & (tc >= 0) & (xy <= r * r)
                best = np.where(ok & (tc < best), tc, best)
        return best


def ray_union(prims, origin, direction):
    """Entry distance into a union of primitives (the first surface a ray meets)."""
    return np.min(np.stack([p.ray(origin, direction) for p in prims]), axis=0)


@functools.lru_cache(maxsize=None)
def brick_stiffness(nu):
    """24x24 stiffness of a unit brick (E = 1) by 2x2x2 Gauss quadrature, trilinear shapes."""
    lam = nu / ((1 + nu) * (1 - 2 * nu))
    mu = 1.0 / (2 * (1 + nu))
    d = np.zeros((6, 6))
    d[:3, :3] = lam
    d[np.arange(3), np.arange(3)] += 2 * mu
    d[np.arange(3, 6), np.arange(3, 6)] = mu
    signs = 2 * CORNERS - 1
    ke = np.zeros((24, 24))
    g = 1 / np.sqrt(3)
    for gp in np.array(np.meshgrid([-g, g], [-g, g], [-g, g])).reshape(3, -1).T:
        # dN/dxi for each corner, then to physical coordinates (x = (xi + 1) / 2).
        dn = np.empty((8, 3))
        for a in range(8):
            f = 1 + signs[a] * gp
            dn[a] = [signs[a, 0] * f[1] * f[2], signs[a, 1] * f[0] * f[2], signs[a, 2] * f[0] * f[1]]
        dn = dn / 8 * 2
        b = np.zeros((6, 24))
        for a in range(8):
            bx, by, bz = dn[a]
            b[0, 3 * a], b[1, 3 * a + 1], b[2, 3 * a + 2] = bx, by, bz
            b[3, 3 * a], b[3, 3 * a + 1] = by, bx
            b[4, 3 * a + 1], b[4, 3 * a + 2] = bz, by
            b[5, 3 * a], b[5, 3 * a + 2] = bz, bx
        ke += b.T @ d @ b / 8  # det J = 1/8, weight 1
    return ke


class Modes:
    """Lowest elastic modes of a normalised shape: omega_hat (rad/s at E = rho = L = 1), the
    surface nodes with outward normals, and each mode's displacement at those nodes."""

    def __init__(self, omega, nodes, normals, shapes):
        self.omega = omega          # (K,)
        self.nodes = nodes          # (S, 3) positions of surface nodes
        self.normals = normals      # (S, 3)
        self.shapes = shapes        # (K, S, 3) mass-normalised displacements


def voxelise(prims, resolution):
    """Occupied voxels (ix, iy, iz) of a union of primitives on a grid of spacing 1/resolution,
    and the grid origin."""
    lo = np.min([p.pos - _half_extent(p) for p in prims], axis=0)
    hi = np.max([p.pos + _half_extent(p) for p in prims], axis=0)
    h = 1.0 / resolution
    dims = np.maximum(1, np.ceil((hi - lo) / h - 1e-9).astype(int))
    origin = (lo + hi) / 2 - dims * h / 2
    idx = np.stack(np.meshgrid(*[np.arange(n) for n in dims], indexing="ij"), -1).reshape(-1, 3)
    centres = origin + (idx + 0.5) * h
    inside = np.zeros(len(idx), bool)
    for p in prims:
        inside |= p.inside(centres)
    return idx[inside], origin, h


def _half_extent(p):
    if p.kind == "cylinder":
        return np.array([p.size[0], p.size[0], p.size[1]])
    return p.size


@functools.lru_cache(maxsize=None)
def modes(shape_key, prims, nu, resolution=12, count=24):
    """Modal analysis of `prims` (a tuple of Primitive, cached by `shape_key` and nu)."""
    vox, origin, h = voxelise(list(prims), resolution)
    corner = (vox[:, None, :] + CORNERS[None]).reshape(-1, 3)
    keys, node_of = np.unique(corner, axis=0, return_inverse=True)
    node_of = node_of.reshape(-1, 8)
    n = len(keys)
    ke = brick_stiffness(nu) * h  # brick of side h: K scales with h (E = 1)
    dof = (3 * node_of[:, :, None] + np.arange(3)).reshape(-1, 24)
    rows = np.repeat(dof, 24, axis=1).ravel()
    cols = np.tile(dof, (1, 24)).ravel()
    k = sp.csc_matrix((np.tile(ke.ravel(), len(vox)), (rows, cols)), shape=(3 * n, 3 * n))
    mass = np.bincount(node_of.ravel(), minlength=n) * (h ** 3 / 8)
    m = sp.diags(np.repeat(mass, 3))
    nev = min(count + 6, 3 * n - 2)
    sigma = -1e-2
    w, v = spla.eigsh(k, k=nev, M=m, sigma=sigma, which="LM", v0=np.ones(3 * n))
    order = np.argsort(w)
    w, v = w[order][6:], v[:, order][:, 6:]
    # Surface nodes: fewer than 8 occupied voxels around them; outward normal points at the empty ones.
    occ = set(map(tuple, vox))
    nodes, normals, ids = [], [], []
    for i, key in enumerate(keys):
        around = [(tuple(key - 1 + c), c) for c in CORNERS]
        empty = [c for cell, c in around if cell not in occ]
        if empty and len(empty) < 8:
            nrm = np.sum(np.array(empty) - 0.5, axis=0)
            if np.linalg.norm(nrm) > 1e-9:
                ids.append(i)
                nodes.append(origin + key * h)
                normals.append(nrm / np.linalg.norm(nrm))
    ids = np.array(ids)
    shapes = v.T.reshape(len(w), n, 3)[:, ids, :]
    return Modes(np.sqrt(np.maximum(w, 0.0)), np.array(nodes), np.array(normals), shapes)
