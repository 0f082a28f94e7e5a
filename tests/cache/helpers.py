"""Inputs shared by the codec tests: small meshes made in code, and the encoder's expected
reconstruction derived from the quantization formula of data_formats/akc.md."""

import importlib.util
from pathlib import Path

import numpy as np

from animkit.cache.reader import CacheReader


def _conformance_generator():
    # The conformance files' generator is the one definition of these test meshes.
    path = Path(__file__).resolve().parents[2] / "data_formats" / "conformance" / "make_conformance.py"
    spec = importlib.util.spec_from_file_location("akc_make_conformance", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


_GENERATOR = _conformance_generator()
grid_mesh = _GENERATOR.grid_mesh
split_cube = _GENERATOR.split_cube  # a cube with split faces: seams for the weld
turning = _GENERATOR.turning


def wave(rest, frames, dtype=np.float32):
    """The conformance files' travelling wave over ``rest``, in ``dtype``."""
    return _GENERATOR.wave(rest, frames).astype(dtype)


def expected_reconstruction(path, positions):
    """What the spec says the decoder must return: lo + round((p - lo) / step) * step, as float32."""
    with CacheReader(path) as reader:
        lo, step = np.array(reader.header.lo), reader.header.step
    p = np.asarray(positions, dtype=np.float64)
    q = np.zeros(p.shape) if step == 0 else np.rint((p - lo) / step)
    return (lo + q * step).astype(np.float32)


def submesh(positions, faces, triangle_count):
    """The first ``triangle_count`` triangles and the vertices they use, renumbered."""
    f = np.asarray(faces)[:triangle_count]
    used = np.unique(f)
    remap = np.full(positions.shape[1], -1)
    remap[used] = np.arange(used.size)
    return positions[:, used], remap[f]


def bit_flip_editors(seed, count, span):
    """``count`` chunk-payload editors (for rewrite_chunk-style forgeries), each XOR-ing one or
    two random bytes among the payload's first ``span`` (wrapped to its length)."""
    rng = np.random.default_rng(seed)
    for _ in range(count):
        flips = [(int(rng.integers(0, span)), int(rng.integers(1, 256))) for _ in range(rng.integers(1, 3))]

        def edit(payload, flips=flips):
            for at, bit in flips:
                payload[at % len(payload)] ^= bit

        yield edit
