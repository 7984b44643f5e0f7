"""Adapters around the third-party robust estimators: Open3D (RANSAC, FGR, ICP), OpenCV and PoseLib.

Each adapter takes already validated numpy arrays (the pipelines check them at their boundary), calls the library
with the library's conventions, and returns numpy arrays in ours (``T_target_source``; ``x_cam2 = R x_cam1 + t``).
Every tuning number the library takes is a named, commented constant of its module. Nothing here validates
input or knows about networks, pipelines or the service.
"""
