"""Data on disk to views in memory: image files (image_io), the loaded views of a split (views),
the Blender / DTU / LLFF loaders, COLMAP models (colmap, colmap_llff), your photos (photos), data
folder checks (data_check), training batches (batching), and the synthetic scene generator
(synthetic/, `python -m internal.data.synthetic`).

May import: internal.core, internal.geometry.
"""
