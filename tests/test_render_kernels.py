"""The generator's compiled kernels and its threads: each equal, bit for bit, to the array code it
replaced, and a drive rendered in worker threads equal to one rendered in order on one thread."""

from concurrent.futures import Future

import numpy as np
import pytest

from curbkit.sim import drive as sim_drive
from curbkit.sim.config import PRESETS, load_drive_config
from curbkit.sim.drive import generate_drive
from curbkit.sim.sensors import _grain, _hash, _rotate_columns, _smooth_noise, cast, make_scene, occluded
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
