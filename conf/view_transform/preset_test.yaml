# The default view transform at preset=test: UVTR over the 4-level FPN.
defaults:
  - uvtr
