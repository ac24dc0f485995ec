"""Hexapole simulator: bead physics, optics and camera synthesis, piezo stage, simulator node."""
