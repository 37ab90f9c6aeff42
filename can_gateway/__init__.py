"""can-gateway: Y-cycle phase recognition and regeneration commands on a wheel loader's CAN bus."""

__version__ = "0.1.0"
