"""Where depth frames come from: recordings, the simulator, depth cameras and plug-ins.

Every source is a :class:`depthpose.sources.base.FrameSource`, opened from a SPEC string by
:func:`depthpose.sources.spec.open_source` (the syntax: ``docs/cameras.md``).  The capture
service publishes a source's frames; ``depthpose track`` and ``depthpose record`` read them.

=====================  =====================================================================
module                 what
=====================  =====================================================================
``base``               the protocol (:class:`FrameSource`, :class:`SourceFrame`), :class:`SourceError`
``spec``               SPEC strings -> sources
``recording``          a recording file, the simulator
``realsense``          Intel RealSense cameras and their ``.bag`` / ``.db3`` recordings (pyrealsense2)
``k4a``                Azure Kinect (and Orbbec Femto) ``.mkv`` recordings (PyAV), live devices (pyk4a)
``distortion``         lens distortion: a distorted depth image resampled to a pinhole one
``plugin``             ``MODULE:FACTORY`` plug-ins; ``example_plugin`` is a documented one that runs
``reader``             a source's frames read on a thread (a blocking camera never blocks its reader)
``collect``            frames into a recording; the empty scene (per-pixel median); background files
=====================  =====================================================================
"""
