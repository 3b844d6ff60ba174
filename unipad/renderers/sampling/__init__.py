"""Sample placement along rays for the renderers (pure, batched functions).

With :mod:`unipad.renderers.compositing` this is the lowest layer of ``unipad.renderers``: it may
import compositing, never a renderer module (base, neus, volsdf, unisurf). Distances t are metres
along unit rays; SDF values and interval lengths used in opacities are in the normalised scene frame
(metres * ``scene_scale``).
"""
