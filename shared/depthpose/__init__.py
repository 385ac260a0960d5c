"""depthpose: real-time full-body pose tracking from one depth camera.

An implementation of Baak, Müller, Bharaj, Seidel and Theobalt, "A Data-Driven
Approach for Real-Time Full Body Pose Reconstruction from a Depth Camera",
ICCV 2011, as a library (this package) and as Zenoh services
(:mod:`depthpose.services`).
"""

__version__ = "0.1.0"
