"""The renderer config group: each option swaps only the renderer node and pulls in the field group
(written once) as renderer.field."""
import pytest
from hydra.errors import ConfigCompositionException
from hydra.utils import instantiate
from omegaconf import OmegaConf

from tests.conftest import ROOT, compose_config
from unipad.app.config_checks import check_config
from unipad.fields.sdf_field import SDFField
from unipad.fields.gaussian_field import GaussianField
from unipad.renderers.gaussian import GaussianRenderer
from unipad.renderers.unisurf import UniSurfRenderer
from unipad.renderers.volsdf import VolSDFRenderer

RENDERERS = ["neus", "volsdf", "unisurf"]


def _without_renderer(cfg) -> dict:
    c = OmegaConf.to_container(cfg, resolve=True)
    c.pop("renderer")
    c["task"].pop("renderer")  # the task holds the renderer by interpolation
    return c


@pytest.mark.parametrize(
    "renderer,cls", [("volsdf", VolSDFRenderer), ("unisurf", UniSurfRenderer), ("gaussian", GaussianRenderer)]
)
def test_config_swaps_only_the_renderer_node(renderer, cls, tmp_path):
    neus = compose_config(["preset=test"], run_dir=tmp_path)
    other = compose_config(["preset=test", f"renderer={renderer}"], run_dir=tmp_path)
    check_config(other)
    assert _without_renderer(other) == _without_renderer(neus)
    assert other.renderer.n_samples == neus.renderer.n_samples
    assert other.renderer.field.in_channels == neus.neck.out_channels
    r = instantiate(other.renderer)
    assert isinstance(r, cls) and r.n_importance == neus.renderer.n_importance
    resolved = OmegaConf.to_container(other.task.renderer, resolve=True)
    assert resolved == OmegaConf.to_container(other.renderer, resolve=True)


@pytest.mark.parametrize("renderer", RENDERERS)
def test_every_renderer_gets_the_field_group(renderer, tmp_path):
    cfg = compose_config(["preset=test", f"renderer={renderer}"], run_dir=tmp_path)
    field = OmegaConf.load(ROOT / "conf" / "field" / "sdf.yaml")
    field.in_channels = cfg.neck.out_channels
    assert OmegaConf.to_container(cfg.renderer.field, resolve=True) == OmegaConf.to_container(field)
    r = instantiate(cfg.renderer)
    assert isinstance(r.field, SDFField) and r.field.in_channels == cfg.neck.out_channels


def test_gaussian_renderer_gets_the_gaussian_field_group(tmp_path):
    cfg = compose_config(["preset=test", "renderer=gaussian", "renderer.field.width=8"], run_dir=tmp_path)
    field = OmegaConf.load(ROOT / "conf" / "field" / "gaussian.yaml")
    field.in_channels, field.width = cfg.neck.out_channels, 8
    assert OmegaConf.to_container(cfg.renderer.field, resolve=True) == OmegaConf.to_container(field)
    r = instantiate(cfg.renderer)
    assert isinstance(r.field, GaussianField) and r.field.hidden[0].in_features == cfg.neck.out_channels
    assert r.field.hidden[-1].out_features == 8


def test_decoder_depth_sets_the_field(tmp_path):
    cfg = compose_config(["preset=test", "decoder_depth=sdf4_rgb3"], run_dir=tmp_path)
    assert (cfg.renderer.field.sdf_layers, cfg.renderer.field.rgb_layers) == (4, 3)
    assert len(instantiate(cfg.renderer).field.sdf_lins) == 4


@pytest.mark.parametrize("key", ["sdf_layers", "sdf_width", "rgb_width", "geo_feat_dim", "lookup", "in_channels"])
def test_old_renderer_field_keys_fail_naming_the_key(key, tmp_path):
    """The field arguments moved to renderer.field.*: the old keys are an error, not ignored."""
    with pytest.raises(ConfigCompositionException, match=f"renderer.{key}"):
        compose_config(["preset=test", f"renderer.{key}=3"], run_dir=tmp_path)
