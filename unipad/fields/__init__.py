"""The fields queried on the unified volume: the SDF field (NeuS / VolSDF / UniSurf) and the Gaussian field; their
lookup and fused kernels are in :mod:`unipad.ops`."""
