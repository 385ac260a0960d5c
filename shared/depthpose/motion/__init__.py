"""Motion capture for the pose database (paper Sect. 2): loaders and retargeting.

- :mod:`depthpose.motion.asf`: CMU / Acclaim ASF skeletons and AMC clips;
- :mod:`depthpose.motion.bvh`: BVH files (CMU conversions such as cgspeed's);
- :mod:`depthpose.motion.clip`: :class:`~depthpose.motion.clip.SourceMotion` (what the
  loaders return), :class:`~depthpose.motion.clip.Motion` (our 20-joint chain's poses,
  resampling, time slices) and :class:`~depthpose.motion.clip.MotionFormatError`;
- :mod:`depthpose.motion.retarget`: source skeleton -> our chain.

Forward kinematics of the chain lives in :mod:`depthpose.kinematics`.
"""
