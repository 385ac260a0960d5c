"""Importers of public depth data into the recording format (:mod:`depthpose.recording`).

One module per source: :mod:`~depthpose.datasets.skeltrack` (12 real Kinect v1 frames,
no joints), :mod:`~depthpose.datasets.utd_mhad` (real Kinect v1 sequences with the Kinect
SDK's skeleton as a reference).
"""
