"""Checkpoint converters between unipad's key names and other stacks (the official UniPAD code, mmdetection3d)."""
