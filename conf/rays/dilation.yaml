# Every I-th pixel of every view (the paper's dilation sampling; I = 16 in its ablation).
_target_: unipad.rays.camera.DilationRays
interval: 16
grid: ${grid}         # depth targets outside the volume's box are not supervised (colour still is)
