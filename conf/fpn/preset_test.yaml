# The default FPN at preset=test: the 4-level FPN (with the UVTR view transform).
defaults:
  - default
