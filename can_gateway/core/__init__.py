"""The pure core: no I/O, no clock, no asyncio, no python-can, no onnxruntime.

Everything here takes time as an argument, so live service, replay and tests
run the very same code at any speed.
"""
