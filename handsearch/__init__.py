"""handsearch: 3D hand pose estimation from depth images, framed as search."""

__version__ = "0.1.0"
