# SparK masked image modelling (Tian et al., ICLR 2023): 60 % of the 32-px patches masked, the mask-aware ConvNeXt
# (zero at masked positions at every layer), densify + light U-Net decoder, per-patch normalised pixel L2 on the
# masked patches. The self-supervised init the official camera pre-training starts from (ImageNet-1k there).
_target_: unipad.heads.image_pretext.SparKPretext
in_channels: ${encoder.dims}
mask:
  _target_: unipad.masking.image_patches.ImagePatchMask
  ratio: 0.6          # SparK's
  patch_size: 32
width: null           # decoder width at stride 32 (null = the backbone's last width; halves 5 times)
