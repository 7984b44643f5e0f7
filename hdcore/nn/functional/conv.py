"""Generalized sparse convolution as gather-GEMM-scatter over a cached kernel map (seed paper, Sec. 3).

    y_u = sum_{i in N(u)} W_i x_{u + i * s_in * dilation}   for u in C_out

Forward and backward both walk the same KernelMap, so the map is built once per (coordinate set, region, stride)
and reused by the backward pass, by every later layer with the same geometry and by the transposed convolution.
"""

from __future__ import annotations

import threading
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from ...sparse.kernels import KernelRegion
from ...sparse.kmap import Bucket, KernelMap, Reduction
from ...sparse.tensor import SparseTensor

__all__ = ["conv", "conv_transpose", "kernel_map_gemm"]


# Scratch buffers up to this size are kept per thread and reused (see _scratch_buffer).
_KEEP_BYTES = 256 << 20
# A bucket of one offset is gathered and multiplied this many rows at a time, so the gathered rows are still in
# cache when the GEMM reads them (measured 15-20 % faster on 3-D scans than one gather per offset).
_CHUNK_ROWS = 16384


class _Scratch(threading.local):
    def __init__(self) -> None:
        self.buffers: dict[tuple[str, torch.dtype], Tensor] = {}


_scratch = _Scratch()


def _scratch_buffer(name: str, rows: int, cols: int, like: Tensor) -> Tensor:
    """Uninitialized [rows, cols] buffer, called ``name``, whose contents are consumed before the caller returns.

    On CPU a fresh allocation this large is a new mmap that page-faults on first touch on every call, which
    measured as slow as the GEMMs writing into it; so one buffer per thread, name and dtype is kept and reused (up
    to ``_KEEP_BYTES``). CUDA's caching allocator already reuses memory, so there it is a plain allocation.
    """
    if like.device.type != "cpu":
        return like.new_empty(rows, cols)
    need = rows * cols
    key = (name, like.dtype)
    buffer = _scratch.buffers.get(key)
    if buffer is None or buffer.numel() < need:
        with torch.inference_mode(False):  # a normal tensor: an inference tensor could not be written outside it
            buffer = like.new_empty(need)
        if need * buffer.element_size() <= _KEEP_BYTES:
            _scratch.buffers[key] = buffer
    return buffer[:need].view(rows, cols)


def _gather_gemm_scatter(features: Tensor, weight: Tensor, kmap: KernelMap, transpose_weight: bool) -> Tensor:
    """sum_k scatter(out_k, gather(in_k, features) @ W_k) over offsets; W_k^T when ``transpose_weight``.

    The buckets of each reduction group are gathered (``index_select``) and multiplied (``mm`` for a bucket of one
    offset, ``bmm`` over the padded slabs otherwise) into a products buffer, in runs of consecutive buckets of at
    most ``_CHUNK_ROWS`` rows: one gather of a run's rows and one of its weight slabs, so small buckets do not pay
    a gather each, and a run's rows are still in cache when its GEMMs read them (a larger bucket of one offset is
    gathered in row chunks). Each group is then summed into the output rows by one ``embedding_bag`` over its
    pre-sorted segments, and the identity offset is one ``addmm_`` on top. That replaced one ``index_add_`` per
    bucket, which sorts its indices on every call on CPU (the sum is 3-4x faster on 3-D scans); the buffer holds at
    most a few rows per point (``kmap.reductions``), so memory stays O(N * C) floats.
    """
    c_out = weight.shape[1] if transpose_weight else weight.shape[2]
    out = None
    buckets = kmap.buckets
    for group in kmap.reductions:
        products = _scratch_buffer("products", group.slots, c_out, features)
        members = buckets[group.first:group.stop]
        first = row = slab = first_row = first_slab = 0
        for b, bucket in enumerate(members):
            size = bucket.in_rows.numel()
            if b > first and row + size - first_row > _CHUNK_ROWS:
                _run_products(features, weight, members[first:b], group, first_row, first_slab, products,
                              transpose_weight)
                first, first_row, first_slab = b, row, slab
            row += size
            slab += bucket.offsets.numel()
        _run_products(features, weight, members[first:], group, first_row, first_slab, products, transpose_weight)
        summed = F.embedding_bag(group.order, products, group.starts, mode="sum")
        out = summed if out is None else out.add_(summed)
    for k in range(kmap.volume):
        if kmap.identity[k]:
            w = weight[k].t() if transpose_weight else weight[k]
            out = features @ w if out is None else out.addmm_(features, w)
    if out is None:
        out = features.new_zeros(kmap.num_out, c_out)
    return out


def _run_products(features: Tensor, weight: Tensor, run: tuple[Bucket, ...], group: Reduction, row: int, slab: int,
                  products: Tensor, transpose_weight: bool) -> None:
    """Fill ``products`` from row ``row`` on with every slot's ``x[in] @ W_k`` for consecutive buckets ``run`` of
    ``group``, whose first slab is the group's slab ``slab``."""
    c_in = features.shape[1]
    size = sum(b.in_rows.numel() for b in run)
    slabs = sum(b.offsets.numel() for b in run)
    w = torch.index_select(weight, 0, group.offsets[slab:slab + slabs])
    w = w.transpose(1, 2) if transpose_weight else w
    in_rows = group.in_rows[row:row + size]
    if len(run) == 1 and slabs == 1 and size > _CHUNK_ROWS:
        gathered = _scratch_buffer("gathered", _CHUNK_ROWS, c_in, features)
        for lo in range(0, size, _CHUNK_ROWS):
            hi = min(size, lo + _CHUNK_ROWS)
            x = torch.index_select(features, 0, in_rows[lo:hi], out=gathered[:hi - lo])
            torch.mm(x, w[0], out=products[row + lo:row + hi])
        return
    x = torch.index_select(features, 0, in_rows, out=_scratch_buffer("gathered", size, c_in, features))
    at = slab_at = 0
    for bucket in run:
        count, height = bucket.offsets.numel(), bucket.rows
        rows = count * height
        if count == 1:
            torch.mm(x[at:at + rows], w[slab_at], out=products[row + at:row + at + rows])
        else:
            torch.bmm(x[at:at + rows].view(count, height, c_in), w[slab_at:slab_at + count],
                      out=products[row + at:row + at + rows].view(count, height, -1))
        at += rows
        slab_at += count


class _KernelMapGemm(torch.autograd.Function):
    """Autograd Function of the gather-GEMM-scatter; backward reuses the forward's kernel map."""

    @staticmethod
    def forward(ctx: Any, features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
        ctx.save_for_backward(features, weight)
        ctx.kmap = kmap
        return _gather_gemm_scatter(features, weight, kmap, transpose_weight=False)

    @staticmethod
    def backward(ctx: Any, grad_out: Tensor) -> tuple[Tensor | None, Tensor | None, None]:
        features, weight = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        grad_features = grad_weight = None
        grad_out = grad_out.contiguous()
        if ctx.needs_input_grad[0]:
            # dL/dx_in = sum over pairs W_k dL/dy_out: the same pairs with inputs and outputs swapped.
            grad_features = _gather_gemm_scatter(grad_out, weight, kmap.transpose(), transpose_weight=True)
        if ctx.needs_input_grad[1]:
            grad_weight = torch.zeros_like(weight)
            for k in range(kmap.volume):
                if kmap.identity[k]:
                    grad_weight[k] = features.t() @ grad_out
            for bucket in kmap.buckets:
                slabs = bucket.offsets.numel()
                x = features.index_select(0, bucket.in_rows).view(slabs, bucket.rows, -1)
                g = grad_out.index_select(0, bucket.out_rows)
                if bucket.padding.numel():
                    g.index_fill_(0, bucket.padding, 0.0)  # one zero factor is enough to cancel a padding slot
                grad_weight[bucket.offsets] = torch.bmm(x.transpose(1, 2), g.view(slabs, bucket.rows, -1))
        return grad_features, grad_weight, None


def kernel_map_gemm(features: Tensor, weight: Tensor, kmap: KernelMap) -> Tensor:
    """Differentiable ``y = sum_k scatter(out_k, x[in_k] @ W_k)``.

    Args:
        features: float [N, C_in] (N = kmap.num_in).
        weight: float [K, C_in, C_out], rows in the region's offset order.
        kmap: pairs per offset.
    Returns:
        float [M, C_out] with M = kmap.num_out.
    """
    if weight.dim() != 3 or weight.shape[0] != kmap.volume or weight.shape[1] != features.shape[1]:
        raise ValueError(
            f"weight must be [K={kmap.volume}, C_in={features.shape[1]}, C_out], got shape {tuple(weight.shape)}"
        )
    if features.shape[0] != kmap.num_in:
        raise ValueError(f"features must have N = {kmap.num_in} rows, got {features.shape[0]}")
    return _KernelMapGemm.apply(features, weight, kmap)


def _check_region(x: SparseTensor, region: KernelRegion) -> None:
    if region.dimension != x.dimension:
        raise ValueError(f"region is {region.dimension}-D but the tensor is {x.dimension}-D")


def conv(x: SparseTensor, weight: Tensor, region: KernelRegion, *, stride: int = 1,
         bias: Tensor | None = None) -> SparseTensor:
    """Generalized sparse convolution.

    Args:
        x: features float [N, C_in] at tensor stride s.
        weight: float [K, C_in, C_out], K = region.volume.
        region: kernel offsets (cube or cross), applied at spacing s * dilation.
        stride: 1 keeps x's coordinates (submanifold convolution); > 1 outputs the coordinates floored to
            multiples of s * stride (strided convolution; the output set is the one strided pooling gives).
        bias: optional float [C_out].
    Returns:
        SparseTensor at stride s * stride with features [M, C_out]; M = N when stride == 1.
    """
    _check_region(x, region)
    if stride < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    out_stride = x.stride * stride
    kmap = x.cache.kernel_map(x.stride, out_stride, region)
    y = kernel_map_gemm(x.features, weight, kmap)
    if bias is not None:
        y = y + bias
    return SparseTensor(y, x.cache.coordinates[out_stride], out_stride, x.cache)


def conv_transpose(x: SparseTensor, weight: Tensor, region: KernelRegion, *, stride: int,
                   bias: Tensor | None = None) -> SparseTensor:
    """Transposed sparse convolution onto the known finer coordinate set at stride ``x.stride / stride``.

    It is the adjoint (with its own weights) of :func:`conv` with the same region and stride: output v receives
    ``W_i x_u`` for every pair (v = u + i * s_fine * dilation) of that convolution's kernel map.

    Args:
        x: features float [M, C_in] at tensor stride s, derived from a tensor at stride s / stride.
        weight: float [K, C_in, C_out].
        region: kernel offsets, as in the matching strided convolution.
        stride: ratio of the input's tensor stride to the output's.
        bias: optional float [C_out].
    Returns:
        SparseTensor at stride s / stride on the cached finer coordinates.
    """
    _check_region(x, region)
    if stride < 1 or x.stride % stride:
        raise ValueError(f"stride must divide the tensor stride {x.stride}, got {stride}")
    fine_stride = x.stride // stride
    if fine_stride not in x.cache.coordinates:
        raise ValueError(f"no coordinate set at stride {fine_stride} in this tensor's cache")
    kmap = x.cache.kernel_map(fine_stride, x.stride, region).transpose()
    y = kernel_map_gemm(x.features, weight, kmap)
    if bias is not None:
        y = y + bias
    return SparseTensor(y, x.cache.coordinates[fine_stride], fine_stride, x.cache)
