"""The capture service: depth frames from the simulator, a recording or a camera plug-in."""
