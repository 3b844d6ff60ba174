# The default FPN at preset=cpu: the 4-level FPN (with the UVTR view transform).
defaults:
  - default
