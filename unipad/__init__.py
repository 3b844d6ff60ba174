"""unipad: masked 3D volumetric differentiable-rendering pre-training for driving perception."""

__version__ = "0.1.0"
