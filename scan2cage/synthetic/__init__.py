"""Synthetic noisy scans with ground truth: objects, simulated sensors, renders and MCAP logs.

``objects2d`` / ``objects3d`` (ρ-regular shapes with declared wall
thickness), ``viewpoints`` (sensor poses, pose noise), ``sensors`` (ray-cast
lidars and depth cameras with clipped noise), ``render`` (textured colour
views), ``messages`` (ROS 2 message dicts) and ``logs`` (whole scenes as
MCAP files with the truth attached).
"""
