"""The speed layer: compiled C kernels, their build cache and worker pool, and the hand-written autograd
Functions, each beside its reference (docs/ops.md lists them with their tests in tests/unit/ops/).

Layer 0: imports only torch and ``unipad.geometry``; the model packages (fields, view transforms,
pretexts) and the synthetic world's camera raycaster (build cache) import it.
"""
