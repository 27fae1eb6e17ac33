"""The generator's compiled kernels and its threads: each equal, bit for bit, to the array code it
replaced, and a drive rendered in worker threads equal to one rendered in order on one thread."""

from concurrent.futures import Future

import numpy as np
import pytest

from curbkit.sim import drive as sim_drive
from curbkit.sim.config import PRESETS, load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.sensors import (
    _GAMMA_LUT,
    _grain,
    _hash,
    _hit_points,
    _levels,
    _pack_rays,
    _road_texture,
    _rotate_columns,
    _shadow_rays,
    _smooth_noise,
    cast,
    make_scene,
    occluded,
)
from curbkit.sim.world import build_world


def _hash_reference(ix, iy, iz):
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (iz.astype(np.int64) * 83492791)
    h = h.astype(np.uint64)
    h ^= h >> np.uint64(13)
    h *= np.uint64(0x5BD1E995)
    h ^= h >> np.uint64(15)
    return (h & np.uint64(0xFFFFFF)).astype(np.float32) / np.float32(2**24)


def _smooth_reference(p, scale):
    q = p / scale
    i = np.floor(q)
    f = q - i
    f = f * f * (3 - 2 * f)
    out = np.zeros(len(p), np.float32)
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = (
                    (f[:, 0] if dx else 1 - f[:, 0])
                    * (f[:, 1] if dy else 1 - f[:, 1])
                    * (f[:, 2] if dz else 1 - f[:, 2])
                )
                out += (w * _hash_reference(i[:, 0] + dx, i[:, 1] + dy, i[:, 2] + dz)).astype(np.float32)
    return out


def test_noise_kernels_equal_the_array_code():
    p = (np.random.default_rng(0).standard_normal((20000, 3)) * 80).astype(np.float32)  # negative cells too
    for scale in (0.012, 0.4, 2.0, 7.0):
        np.testing.assert_array_equal(_smooth_noise(p, scale), _smooth_reference(p, scale))
        q = np.floor(p / scale)
        np.testing.assert_array_equal(_grain(p, scale), _hash_reference(q[:, 0], q[:, 1], q[:, 2]))
    q = np.floor(p[:, :2] / 0.3)  # the tiles' mixed float32 / float64 call
    zeros = np.zeros(len(p))
    np.testing.assert_array_equal(_hash(q[:, 0], q[:, 1], zeros), _hash_reference(q[:, 0], q[:, 1], zeros))


def test_the_camera_passes_equal_the_array_code():
    """The hit rays' points, directions and facing normals, the road's texture, the shadow rays, the
    8-bit levels and the packed rays: the same bits as the numpy expressions they replaced (and a
    NaN colour is black, not a read out of the gamma table)."""
    rng = np.random.default_rng(0)
    n = 20_000
    dirs = rng.normal(size=(n, 3)).astype(np.float32)
    normal = rng.normal(size=(n, 3)).astype(np.float32)
    normal[:50] = 0.0  # a zero normal: sign 0
    normal[50:100] = np.cross(dirs[50:100], [0.0, 0.0, 1.0]).astype(np.float32)  # across the ray
    t_hit = rng.uniform(0.5, 80.0, n).astype(np.float32)
    origin = np.array([3.5, -2.25, 1.75], np.float32)
    h = np.flatnonzero(rng.uniform(size=n) < 0.7)
    p, d, nn = _hit_points(h, origin, dirs, t_hit, normal)
    o = np.broadcast_to(origin, dirs.shape)
    want_n = normal[h] * -np.sign((normal[h] * dirs[h]).sum(1, keepdims=True) + np.float32(1e-12))
    assert np.array_equal(p, o[h] + dirs[h] * t_hit[h, None]) and np.array_equal(d, dirs[h])
    assert np.array_equal(nn, want_n)

    color = rng.uniform(-0.2, 1.2, (n, 3)).astype(np.float32)
    noise = rng.standard_normal((n, 3), dtype=np.float32)
    idx = np.sort(rng.choice(2 * n, n, replace=False))
    for std in (0.0, 2.0, 400.0):
        code = (np.clip(color, 0, 1) * 4095).astype(np.int32)
        level = _GAMMA_LUT[code]
        level += np.float32(std) * noise * (0.5 + level / 255.0)
        want = np.zeros((2 * n, 3), np.uint8)
        want[idx] = np.clip(level, 0, 255).astype(np.uint8)
        got = np.zeros((2 * n, 3), np.uint8)
        _levels(color, _GAMMA_LUT, noise, np.float32(std), idx, got)
        assert np.array_equal(got, want)
    bad = color.copy()
    bad[7] = np.nan
    got = np.zeros((2 * n, 3), np.uint8)
    _levels(bad, _GAMMA_LUT, np.zeros_like(noise), np.float32(0.0), idx, got)
    assert (got[idx[7]] == 0).all()

    k = np.flatnonzero(rng.uniform(size=len(p)) < 0.5)
    tex = np.ones((len(p), 3), np.float32)
    _road_texture(p, k, tex)
    want = np.ones((len(p), 3), np.float32)
    want[k] *= (0.8 + 0.3 * _grain(p[k], 0.03) + 0.35 * (_smooth_noise(p[k], 2.0) - 0.5))[:, None]
    assert np.array_equal(tex, want)
    sun = np.array([0.3, -0.5, 0.81], np.float32)
    lit = np.flatnonzero(rng.uniform(size=len(p)) < 0.6)
    shadow = _shadow_rays(p, nn, lit, sun)
    assert np.array_equal(shadow[:, :3], p[lit] + 0.02 * nn[lit]) and (shadow[:, 3:] == sun).all()

    rays = np.empty((n, 6), np.float32)
    _pack_rays(o, dirs.astype(np.float64), rays)  # a broadcast origin, float64 directions
    assert np.array_equal(rays[:, :3], o) and np.array_equal(rays[:, 3:], dirs.astype(np.float64).astype(np.float32))


def test_column_rotation_equals_einsum():
    rng = np.random.default_rng(1)
    R = rng.standard_normal((300, 3, 3))
    d = rng.standard_normal((300, 32, 3))
    np.testing.assert_array_equal(_rotate_columns(R, d), np.einsum("cij,ckj->cki", R, d))


def test_occlusion_test_agrees_with_the_first_hit():
    world = build_world(PRESETS["ci"].route, np.random.default_rng(0))
    scene = make_scene(world)
    rng = np.random.default_rng(2)
    o = world.vertices[rng.integers(0, len(world.vertices), 20000)] + [0, 0, 0.05]
    d = rng.standard_normal((20000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t_hit, _, _ = cast(scene, o, d)
    assert 0.05 < np.isfinite(t_hit).mean() < 0.95  # both outcomes are tested
    np.testing.assert_array_equal(occluded(scene, o, d), np.isfinite(t_hit))


class _InOrder:
    """An executor that runs each task at once, in the calling thread: the serial loop."""

    def __init__(self, max_workers=None) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        pass

    def submit(self, fn, *args, **kwargs) -> Future:
        f = Future()
        f.set_result(fn(*args, **kwargs))
        return f


def test_threaded_generation_equals_the_serial_loop(tiny_drive_dir, tiny_overrides, tmp_path, monkeypatch):
    monkeypatch.setattr(sim_drive, "ThreadPoolExecutor", _InOrder)
    serial = generate_drive(load_drive_config("ci", tiny_overrides), tmp_path / "serial", progress=False)
    assert (serial / "bag/bag.mcap").read_bytes() == (tiny_drive_dir / "bag/bag.mcap").read_bytes()
    labels = sorted(p.relative_to(serial) for p in (serial / "labels").rglob("*.png"))
    threaded = sorted(p.relative_to(tiny_drive_dir) for p in (tiny_drive_dir / "labels").rglob("*.png"))
    assert labels and labels == threaded
    assert all((serial / p).read_bytes() == (tiny_drive_dir / p).read_bytes() for p in labels)


def test_steps_taken_out_of_order_are_refused():
    ahead = sim_drive._Ahead(_InOrder(), iter([("a", [lambda: 1]), ("b", [lambda: 2])]), ahead=1)
    with pytest.raises(RuntimeError, match="step b taken out of order"):
        ahead.take("b")
    assert ahead.take("a") == [1] and ahead.take("b") == [2]
