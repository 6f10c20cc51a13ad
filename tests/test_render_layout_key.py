"""A render does not depend on the target's layout (placement, translations), only on where
the rods of the image stand: rigs that differ in their layout share render-cache entries
and scenes (linescan reproduce's comparison layout renders only the rods that moved)."""

import numpy as np
import pytest

from calib.rig import load_rig
from sim import render
from sim.cache import RenderCache
from sim.scene import RigScene

pytestmark = pytest.mark.render

RODS = [np.array([[-300.0, 450.0], [-200.0, 450.0]]), np.array([[100.0, 500.0]])]


def _layouts():
    own = load_rig()
    other = own.with_overrides({"target": {"placement": "zigzag", "translations": 3}})
    assert own.to_dict()["target"] != other.to_dict()["target"]
    return own, other


def test_layouts_share_the_key_and_the_scene():
    own, other = _layouts()
    assert render.radiance_key_parts(own) == render.radiance_key_parts(other)
    assert render.get_scene(own) is render.get_scene(other)
    shinier = own.with_overrides({"target.rod_reflectance": 0.37})        # not layout
    assert render.radiance_key_parts(shinier) != render.radiance_key_parts(own)


def test_the_same_rods_render_the_same_bits_under_either_layout(tmp_path):
    own, other = _layouts()
    cache = RenderCache(tmp_path / "cache")
    first = render.render_lines(own, RODS, 1, spp=2, seed=3, cache=cache)
    assert (cache.hits, cache.misses) == (0, 2)
    again = render.render_lines(other, RODS, 1, spp=2, seed=3, cache=cache)
    assert (cache.hits, cache.misses) == (2, 2)
    scene = RigScene(other)                         # a fresh scene of the other layout
    fresh = []
    for i, xy in enumerate(RODS):                   # what render_lines computes on a miss
        scene.place_rods(xy[:, 0], xy[:, 1])
        fresh.append(scene.render_line(1, 2, render.derive_seed(3, 1, i, "render")))
    np.testing.assert_array_equal(first, again, strict=True)
    np.testing.assert_array_equal(first, np.stack(fresh), strict=True)
