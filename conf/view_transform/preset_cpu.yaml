# The default view transform at preset=cpu: the paper's LSS lifting (ASPP depth net) on the one-output
# stage-3 FPN. Measured against UVTR over the 4-level FPN (10 epochs, modality=camera encoder=convnext_nano):
# val depth abs-rel 0.428 vs 0.598, PSNR 16.9 vs 16.9 dB, 12 % less wall time (docs/benchmarks.md).
defaults:
  - lss_aspp
