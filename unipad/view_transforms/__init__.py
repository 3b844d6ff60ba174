"""Camera view transforms: multi-view FPN features -> unified voxel volume [B, C, Z, Y, X]."""
