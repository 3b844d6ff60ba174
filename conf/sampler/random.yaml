# K random pixels per view (the paper's random sampling).
_target_: unipad.samplers.rays.RandomRays
rays_per_view: ${budget.rays_per_view}
