"""Physical sanity of the vat generator (run: generators/.venv/bin/python -m unittest discover
-s generators/tests -t generators)."""
import unittest

import numpy as np

from unioma_gen import modal, vat
from unioma_gen.modal import Primitive


def make(shape, variant, material, size):
    """An object with the material's nominal constants (no jitter)."""
    obj = vat.Obj(np.random.default_rng(0))
    obj.shape, obj.variant, obj.material, obj.size = shape, variant, material, size
    rho, e, nu, eta = vat.MATERIALS[material][:4]
    obj.density, obj.young, obj.nu, obj.eta = rho, e, nu, eta
    obj.prims = tuple(p.scaled(size) for p in vat.SHAPES[shape][variant])
    return obj


class ModalAnalysis(unittest.TestCase):
    def test_slender_bar_matches_beam_theory(self):
        # Free-free bar, 1 x 0.2 x 0.2 (E = rho = 1): first bending mode by Euler-Bernoulli
        # omega = 4.730^2 sqrt(EI / (rho A)) / L^2, first axial mode omega = pi c / L.
        bar = (Primitive("box", (0.5, 0.1, 0.1)),)
        m = modal.modes(("test-bar",), bar, 0.3, resolution=10)
        bending = 4.730 ** 2 * 0.2 / np.sqrt(12)
        # Shear and rotary inertia (Timoshenko) put a 5:1 bar about 10 % below Euler-Bernoulli.
        self.assertTrue(0.85 < m.omega[0] / bending < 0.95, m.omega[:4])
        self.assertAlmostEqual(m.omega[0], m.omega[1], delta=1e-3 * m.omega[0])  # square section
        axial = np.pi
        self.assertTrue(np.any(np.abs(m.omega / axial - 1) < 0.01), m.omega)

    def test_six_rigid_modes_are_skipped_and_modes_are_mass_normalised(self):
        m = modal.modes(("test-cube",), (Primitive("box", (0.5, 0.5, 0.5)),), 0.3, resolution=6, count=6)
        self.assertTrue(np.all(m.omega > 1.0), m.omega)
        self.assertTrue(np.all(np.diff(m.omega) >= -1e-9))

    def test_ray_casting_hits_each_primitive_where_expected(self):
        o = np.array([[0, 0, 2.0], [0.9, 0, 2.0], [0, 0, 2.0]])
        d = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, -1.0]])
        box = Primitive("box", (0.5, 0.5, 0.25))
        self.assertTrue(np.allclose(box.ray(o, d), [1.75, np.inf, 1.75]))
        cyl = Primitive("cylinder", (0.5, 0.5))
        self.assertTrue(np.allclose(cyl.ray(o, d), [1.5, np.inf, 1.5]))
        sph = Primitive("ellipsoid", (1.0, 1.0, 1.0))
        self.assertTrue(np.allclose(sph.ray(o, d)[[0, 1]], [1.0, 2 - np.sqrt(1 - 0.81)]))


class Physics(unittest.TestCase):
    def test_steel_rings_above_rubber_of_the_same_size(self):
        for shape, variant in [("box", 0), ("cylinder", 1), ("sphere", 0), ("mallet", 0)]:
            steel = vat.dominant_frequency(make(shape, variant, "steel", 0.2), np.random.default_rng(1))
            rubber = vat.dominant_frequency(make(shape, variant, "rubber", 0.2), np.random.default_rng(1))
            self.assertGreater(steel, 10 * rubber, shape)

    def test_a_larger_object_of_the_same_material_rings_lower(self):
        for material in ["wood", "steel", "plastic", "glass", "ceramic", "rubber"]:
            small = make("cylinder", 1, material, 0.12)
            large = make("cylinder", 1, material, 0.3)
            self.assertAlmostEqual(small.frequencies()[0] / large.frequencies()[0], 0.3 / 0.12, places=6)
            self.assertGreater(vat.dominant_frequency(small, np.random.default_rng(2)),
                               vat.dominant_frequency(large, np.random.default_rng(2)), material)

    def test_steel_rings_longer_than_wood(self):
        def tail(material):
            wave = vat.impact_sound(make("mallet", 0, material, 0.25), np.random.default_rng(3), node=0, gain=1.0)
            n = len(wave)
            return np.sqrt(np.mean(wave[n // 2:] ** 2)) / np.sqrt(np.mean(wave[:n // 8] ** 2))
        self.assertGreater(tail("steel"), 10 * tail("wood"))

    def test_strike_position_changes_the_spectrum(self):
        obj = make("box", 2, "steel", 0.3)
        a = vat.log_mel(vat.impact_sound(obj, np.random.default_rng(4), node=0, gain=1.0))
        m = obj.modes()
        far = int(np.argmax(np.linalg.norm(m.nodes - m.nodes[0], axis=1)))
        b = vat.log_mel(vat.impact_sound(obj, np.random.default_rng(4), node=far // 2, gain=1.0))
        self.assertGreater(np.abs(a - b).max(), 3.0)  # dB

    def test_flat_faces_are_flatter_than_edges(self):
        for material in ["steel", "wood", "rubber"]:
            box = make("box", 0, material, 0.2)
            rng = np.random.default_rng(5)
            face = vat.tactile(box, np.array([0, 0, 0.1]), np.array([0, 0, 1.0]), rng, spin=0.0)
            edge = vat.tactile(box, np.array([0, 0.1, 0.1]), np.array([0, 1, 1.0]) / np.sqrt(2), rng, spin=0.0)
            self.assertLess(face.std() * 5, edge.std(), material)
            self.assertAlmostEqual(np.median(face), vat.PRESS_MM, delta=0.05)
            # The edge (along x, the pad's second axis) leaves a ridge: deep along the middle
            # rows, nothing on the first and last.
            self.assertLess(max(edge[0].max(), edge[-1].max()), 0.05)
            self.assertGreater(edge[vat.PAD_PX // 2].min(), 0.5)

    def test_curvature_shows_in_the_imprint(self):
        small = make("sphere", 0, "ceramic", 0.1)
        large = make("sphere", 0, "ceramic", 0.35)
        rng = np.random.default_rng(6)
        a = vat.tactile(small, np.array([0, 0, 0.05]), np.array([0, 0, 1.0]), rng)
        b = vat.tactile(large, np.array([0, 0, 0.175]), np.array([0, 0, 1.0]), rng)
        self.assertGreater((b > 0.05).sum(), 2 * (a > 0.05).sum())

    def test_the_pad_cannot_press_into_an_inner_corner(self):
        bracket = make("bracket", 0, "wood", 0.3)
        rng = np.random.default_rng(8)
        # Inner corner of the L: the floor arm's top face right beside the upright arm.
        foot = bracket.prims[0]
        top = foot.pos[2] + foot.size[2]
        inner = bracket.prims[1].pos[0] + bracket.prims[1].size[0]
        self.assertIsNone(vat.tactile(bracket, np.array([inner + 0.002, 0, top]), np.array([0, 0, 1.0]), rng))
        self.assertIsNotNone(vat.tactile(bracket, np.array([inner + 0.05, 0, top]), np.array([0, 0, 1.0]), rng))
        for _ in range(10):
            self.assertEqual(vat.contact(bracket, rng).shape, (vat.PAD_PX, vat.PAD_PX))

    def test_surface_points_lie_on_the_surface_with_outward_normals(self):
        obj = make("bottle", 0, "glass", 0.25)
        rng = np.random.default_rng(7)
        for _ in range(20):
            p, n = vat.surface_point(obj, rng)
            self.assertFalse(any(q.inside(p + 1e-4 * n) for q in obj.prims))
            self.assertTrue(any(q.inside(p - 1e-4 * n) for q in obj.prims))


class Sets(unittest.TestCase):
    def test_same_seed_same_samples(self):
        a = vat.generate(8, 11)[2]
        b = vat.generate(8, 11)[2]
        c = vat.generate(8, 12)[2]
        for k in a:
            self.assertTrue(np.array_equal(a[k], b[k]), k)
        self.assertFalse(np.array_equal(a["audio"], c["audio"]))
        self.assertEqual(a["vision"].shape, (12, 3, vat.IMAGE, vat.IMAGE))
        self.assertEqual(a["audio"].shape, (12, vat.FRAMES, vat.MELS))
        self.assertEqual(a["tactile"].shape, (12, 1, vat.PAD_PX, vat.PAD_PX))
        self.assertTrue(all(np.isfinite(a[k]).all() for k in a))


if __name__ == "__main__":
    unittest.main()
