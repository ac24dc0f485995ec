"""Hexapole bring-up: orchestration on top of every other package (graph launcher, sessions, calibration runs,
trap-and-move, operator tools, paper experiments, benchmarks). Nothing in the packages imports it; tests and scripts do."""
