# The default FPN at preset=cpu: stage 3 only, one output (with the LSS view transform; stage 4 of a
# 96 x 192 px image is a 3 x 6 map). view_transform=uvtr fpn=default is the 4-level alternative.
defaults:
  - stage3
