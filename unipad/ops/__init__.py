"""Hand-written speed kernels and autograd Functions, each beside its reference."""
