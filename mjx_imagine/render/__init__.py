"""Headless drawing: the rasteriser (raster.py: frames with imagined ghosts), videos (video.py) and
figures (figures.py: terrain figures, run plots)."""
