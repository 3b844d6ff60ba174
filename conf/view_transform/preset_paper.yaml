# The default view transform at preset=paper: the paper's LSS lifting with the ASPP depth net.
defaults:
  - lss_aspp
