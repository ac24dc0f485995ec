"""Hexapole camera: image sources for the tracker (OpenCV, video and TIFF files, GenICam through harvesters)."""
