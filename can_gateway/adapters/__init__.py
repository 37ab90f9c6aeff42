"""Thin adapters around the pure core: cantools codec, python-can bus, onnxruntime scorer, notify, metrics."""
