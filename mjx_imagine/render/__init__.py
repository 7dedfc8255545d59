"""Headless drawing: the rasteriser (raster.py: frames with imagined ghosts), videos (video.py) and
figures (figures.py: terrain figures, run plots)."""

# The modules other packages and the benchmarks may import (tests/test_api.py checks that they
# import no others); naming them here imports nothing.
__all__ = ["figures", "raster", "video"]
