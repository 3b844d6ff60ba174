# The default FPN at preset=paper: stage 4 only, one output (official).
defaults:
  - stage4
