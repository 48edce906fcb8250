"""Cameras behind the controller's `Camera` protocol that are not the simulator: a RealSense RGB-D
camera (realsense.py) and recorded frames played back (replay.py)."""
