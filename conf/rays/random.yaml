# K random pixels per view (the paper's random sampling).
_target_: unipad.rays.camera.RandomRays
rays_per_view: ${budget.rays_per_view}
grid: ${grid}         # depth targets outside the volume's box are not supervised (colour still is)
