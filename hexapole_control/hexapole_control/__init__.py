"""Hexapole control: force model, inverse model and current allocation, controllers and their nodes."""
