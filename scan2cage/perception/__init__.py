"""Sound shape bounds P⁻ ⊆ P_true ⊆ P⁺ from range records (``ingest.records``).

``assumptions`` (the named model), ``planar`` (2D scans), ``volume`` (3D frames),
``tangent_balls`` (certainly-occupied sets), ``direction_maps`` (per-frame
direction maps), ``grid`` (cell sets, exact polygons and meshes), ``slicing``
(3D → 2D at a height), ``pipeline`` (log → bounds). Compute only: the files and
figures are :mod:`scan2cage.report`'s.
"""
