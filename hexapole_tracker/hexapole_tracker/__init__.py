"""Hexapole tracker: 3-D bead tracking from camera images (centroid, radial profile, z model)."""
