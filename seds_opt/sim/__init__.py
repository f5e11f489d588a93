"""Simulated validation in pybullet: the Katana 6M180 arm, its low-level control, camera and scene.

Importing this package does not import pybullet; the sub-modules do, so ``import seds_opt`` stays light.
"""
