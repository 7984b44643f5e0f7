from __future__ import annotations

import pytest
import torch

from hdcore import nn as snn
from hdcore.models import UNet, UNetConfig, build_model, model_config
from hdcore.sparse import collate, split

from ..sparse.reference import random_coordinates


def _items(dimension: int, sizes=(120, 90), extent=8):
    coords = [random_coordinates(n, dimension, extent, seed=i)[:, 1:] for i, n in enumerate(sizes)]
    return coords, [torch.ones(len(c), 1) for c in coords]


CONFIGS = [
    UNetConfig(dimension=3, channels=(8, 16, 16)),
    UNetConfig(dimension=6, channels=(8, 8), down="conv", up="transpose"),
    UNetConfig(dimension=16, channels=(8, 8, 8), region="cross", norm="instance"),
    UNetConfig(dimension=4, channels=(8, 8), context_blocks=1),
    UNetConfig(dimension=4, channels=(8, 8, 8), context_blocks=1, level_regions=("cube", "cross", "cross")),
]


class TestUNet:
    @pytest.mark.parametrize("config", CONFIGS)
    def test_one_logit_per_point(self, config):
        coords, feats = _items(config.dimension)
        logits = UNet(config)(collate(coords, feats))
        assert logits.shape == (sum(len(c) for c in coords),)
        assert torch.isfinite(logits).all()

    @pytest.mark.parametrize("config", CONFIGS)
    def test_batch_items_do_not_interact(self, config):
        torch.manual_seed(0)
        model = UNet(config).eval()
        coords, feats = _items(config.dimension)
        with torch.no_grad():
            x = collate(coords, feats)
            together = split(x, model(x))
            alone = model(collate(coords[:1], feats[:1]))
        torch.testing.assert_close(together[0], alone, rtol=1e-5, atol=1e-5)

    def test_gradients_reach_every_parameter(self):
        model = UNet(CONFIGS[0])
        coords, feats = _items(3)
        model(collate(coords, feats)).sum().backward()
        assert all(p.grad is not None for p in model.parameters())

    def test_config_round_trip(self):
        model = build_model(CONFIGS[2].to_dict())
        assert isinstance(model, UNet) and model.config == CONFIGS[2]
        assert model_config(model) == CONFIGS[2].to_dict()

    def test_wrong_dimension(self):
        coords, feats = _items(4)
        with pytest.raises(ValueError, match="4-D"):
            UNet(CONFIGS[0])(collate(coords, feats))

    @pytest.mark.parametrize("field,value", [("region", "ball"), ("down", "max"), ("channels", ()), ("dimension", 0)])
    def test_invalid_config(self, field, value):
        with pytest.raises(ValueError, match=field):
            UNetConfig(**{"dimension": 3, field: value})

    @pytest.mark.parametrize("level_regions,match", [(("cube",), "one region per level"),
                                                     (("cube", "ball", "cross"), "'cube' or 'cross'")])
    def test_invalid_level_regions(self, level_regions, match):
        with pytest.raises(ValueError, match=match):
            UNetConfig(dimension=4, channels=(8, 8, 8), level_regions=level_regions)

    def test_level_regions_give_each_level_its_kernels(self):
        model = UNet(CONFIGS[-1])
        volumes = sorted(m.weight.shape[0] for m in model.modules() if isinstance(m, snn.Conv) and m.region.size == 3)
        # cube 3^4 = 81 at level 0: stem, 2 encoder, fuse, 2 decoder convs; cross 9 at levels 1-2: 4 encoder, fuse,
        # 2 decoder convs.
        assert volumes == [9] * 7 + [81] * 6

    @pytest.mark.parametrize("region", ["cube", "cross"])
    def test_uniform_level_regions_are_the_single_region_net(self, region):
        torch.manual_seed(0)
        plain = UNet(UNetConfig(dimension=4, channels=(8, 8), region=region, context_blocks=1)).eval()
        per_level = UNet(UNetConfig(dimension=4, channels=(8, 8), region="cube", context_blocks=1,
                                    level_regions=(region, region))).eval()
        per_level.load_state_dict(plain.state_dict())
        coords, feats = _items(4)
        with torch.no_grad():
            torch.testing.assert_close(per_level(collate(coords, feats)), plain(collate(coords, feats)))

    def test_metadata_without_level_regions_is_unchanged(self):
        assert "level_regions" not in CONFIGS[0].to_dict()
        assert UNetConfig.from_dict(CONFIGS[-1].to_dict()) == CONFIGS[-1]
        assert CONFIGS[-1].to_dict()["level_regions"] == ["cube", "cross", "cross"]

    def test_unknown_architecture_type(self):
        with pytest.raises(ValueError, match="type"):
            build_model({"type": "transformer"})
