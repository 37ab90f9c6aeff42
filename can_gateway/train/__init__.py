"""Training, experiments and export of the phase-recognition models (the `train` extra).

The only package that may import torch. Importing `can_gateway.train` itself
imports nothing heavy: `metrics` is numpy-only and is used by `evaluate` at
runtime too; `models`, `fit`, `matrix` and `export` need torch.
"""
