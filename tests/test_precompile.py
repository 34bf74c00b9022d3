"""The CUDA kernel precompile (benchmarks/precompile_cuda.py) on the CPU: the block_dims of tiled launches."""

import importlib.util
from pathlib import Path

import numpy as np
import warp as wp

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "precompile_cuda.py"


def load_script():
    spec = importlib.util.spec_from_file_location("precompile_cuda", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@wp.kernel
def _tile_sum(x: wp.array2d[float], out: wp.array[float]):
    i = wp.tid()
    t = wp.tile_load(x[i], shape=8)
    wp.tile_store(out, wp.tile_sum(t), offset=i)


def test_tiled_launches_record_the_block_dim_they_ask_for_on_the_cpu():
    """The CPU runs a tiled launch one thread a tile whatever it asks for; the recorder keeps what it asked for, so
    that the CUDA variant of that block_dim (its own cache entry) is compiled too."""
    pc = load_script()
    x = wp.array(np.arange(16, dtype=np.float32).reshape(2, 8), device="cpu")
    out = wp.zeros(2, dtype=float, device="cpu")
    original = wp.launch_tiled
    with pc.tiled_block_dims() as asked:
        wp.launch_tiled(_tile_sum, dim=2, inputs=[x, out], block_dim=64, device="cpu")
    np.testing.assert_allclose(out.numpy(), [28.0, 92.0])  # the launch itself ran
    module = _tile_sum.module
    assert asked == {module: {64}}
    assert wp.launch_tiled is original  # the wrapper is gone afterwards
    assert module.get_module_identifier(64) != module.get_module_identifier(module.options["block_dim"])
