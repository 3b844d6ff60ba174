# Sum the LiDAR and camera volumes (the official fusion; channels must match).
_target_: unipad.necks.fusion.SumFusion
