# The default view transform at preset=cpu: UVTR over the 4-level FPN.
defaults:
  - uvtr
