"""The numerics: pure functions and Flax modules on arrays, with shapes in their docstrings.

encoding, freq_reg, ray_sampling, rendering, math_utils   integrated positional encoding, FreeNeRF's
    frequency masks, sampling along rays, volume rendering
models, nerf_model   mip-NeRF (with the masked encoding) and plain NeRF
losses, schedules    training losses and step schedules
image_metrics, lpips PSNR / SSIM on the host, LPIPS in jax.numpy
parallel             data-parallel meshes and sharded jit (jax.sharding)
errors               the library's typed errors (every layer raises them)

May import: nothing of internal outside core.
"""
