"""The features service: preparation, viewing direction and geodesic extrema per frame."""
