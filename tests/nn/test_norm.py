from __future__ import annotations

import torch

from hdcore.nn import BatchNorm, InstanceNorm, ReLU
from hdcore.nn import functional as F
from hdcore.sparse import collate

from ..conftest import assert_close
from ..sparse.reference import random_coordinates


def _batch():
    a = random_coordinates(50, 3, 5, seed=1)[:, 1:]
    b = random_coordinates(70, 3, 5, seed=2)[:, 1:]
    g = torch.Generator().manual_seed(0)
    return collate([a, b], [torch.randn(len(a), 4, generator=g, dtype=torch.float64) * 3 + 1,
                            torch.randn(len(b), 4, generator=g, dtype=torch.float64)])


class TestInstanceNorm:
    def test_zero_mean_unit_variance_per_item(self):
        x = _batch()
        y = F.instance_norm(x.features, x.batch_index, x.batch_size)
        for b in range(2):
            f = y[x.batch_index == b]
            assert_close(f.mean(0), torch.zeros(4, dtype=torch.float64))
            torch.testing.assert_close(f.var(0, unbiased=False), torch.ones(4, dtype=torch.float64), rtol=1e-4, atol=1e-4)

    def test_items_do_not_interact(self):
        x = _batch()
        y = InstanceNorm(4).double()(x).features
        changed = x.features.clone()
        changed[x.batch_index == 1] *= 10
        y2 = InstanceNorm(4).double()(x.replace(changed)).features
        assert_close(y[x.batch_index == 0], y2[x.batch_index == 0])

    def test_single_item_matches_torch_instance_norm(self):
        g = torch.Generator().manual_seed(3)
        f = torch.randn(40, 6, generator=g, dtype=torch.float64) * 2 + 5
        y = F.instance_norm(f, torch.zeros(40, dtype=torch.long), 1)
        ref = torch.nn.functional.instance_norm(f.T[None], eps=1e-5)[0].T
        assert_close(y, ref)

    def test_gradcheck(self):
        x = _batch()
        f = x.features.clone().requires_grad_(True)
        assert torch.autograd.gradcheck(lambda v: F.instance_norm(v, x.batch_index, 2), (f,))

    def test_rows_in_any_order_match_grouped_rows(self):
        # collate groups rows by item (each item is then normalized on its own rows); shuffled rows take the
        # segment path, which must give every row the same value.
        x = _batch()
        grouped = F.instance_norm(x.features, x.batch_index, 2)
        order = torch.randperm(len(x.features), generator=torch.Generator().manual_seed(4))
        shuffled = F.instance_norm(x.features[order], x.batch_index[order], 2)
        assert_close(shuffled, grouped[order])

    def test_batched_item_is_the_item_alone_to_the_bit(self):
        # A near-constant channel divides by ~sqrt(eps): any change of summation order between a batched and a
        # lone item would grow layer after layer, so the two must be equal, not just close.
        g = torch.Generator().manual_seed(5)
        a = torch.randn(300, 8, generator=g) * 1e-4 + 1
        b = torch.randn(200, 8, generator=g)
        index = torch.cat([torch.zeros(300, dtype=torch.long), torch.ones(200, dtype=torch.long)])
        together = F.instance_norm(torch.cat([a, b]), index, 2)
        assert torch.equal(together[:300], F.instance_norm(a, torch.zeros(300, dtype=torch.long), 1))
        assert torch.equal(together[300:], F.instance_norm(b, torch.zeros(200, dtype=torch.long), 1))

    def test_one_row_and_empty_items(self):
        f = torch.randn(5, 3, dtype=torch.float64)
        index = torch.tensor([0, 2, 2, 2, 2])  # item 1 empty, item 0 a single row
        y = F.instance_norm(f, index, 3)
        assert_close(y[0], torch.zeros(3, dtype=torch.float64))
        assert_close(y[1:], F.instance_norm(f[1:], torch.zeros(4, dtype=torch.long), 1))
        assert F.instance_norm(f[:1], torch.zeros(1, dtype=torch.long), 1).abs().max() == 0


class TestBatchNorm:
    def test_matches_batchnorm1d(self):
        x = _batch()
        bn = BatchNorm(4).double()
        ref = torch.nn.BatchNorm1d(4).double()
        assert_close(bn(x).features, ref(x.features))

    def test_relu(self):
        x = _batch()
        assert_close(ReLU()(x).features, x.features.clamp(min=0))
