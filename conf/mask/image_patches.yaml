# SparK-style image mask: 32-px patches, 30 % masked (official MaskConvNeXt).
_target_: unipad.masking.image_patches.ImagePatchMask
ratio: 0.3
patch_size: 32
