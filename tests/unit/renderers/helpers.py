"""Shared by the renderer tests: one call of a pure render function from flat keyword arguments."""
from dataclasses import fields

from unipad.renderers.base import RenderQuery

QUERY_KEYS = {f.name for f in fields(RenderQuery)}


def render(render_fn, field_fn, grid, origins, directions, *args, **kw):
    """render_fn(RenderQuery(field_fn, grid, origins, directions, <query keys of kw>), *args, <other kw>)."""
    query = RenderQuery(field_fn, grid, origins, directions, **{k: v for k, v in kw.items() if k in QUERY_KEYS})
    return render_fn(query, *args, **{k: v for k, v in kw.items() if k not in QUERY_KEYS})
