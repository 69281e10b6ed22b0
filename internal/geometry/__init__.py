"""Camera geometry in numpy and JAX: pinhole cameras, pixel rays and NDC (camera), the ray
containers (rays), camera paths for videos (camera_paths), RegNeRF's random unobserved poses
(random_poses).

May import: internal.core.
"""
