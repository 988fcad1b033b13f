"""Segmentation: image -> per-pixel class probabilities P (C, H, W) behind ``segment(frame) -> P``.

This package's ``__init__`` imports nothing heavy: the torch-based modules (``bisenet``, ``train``)
are imported by name, so the torch-free ones (``oracle``, ``metrics``, ``dataset``)
work without torch installed.
"""
