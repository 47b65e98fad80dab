"""Route geometry for N robots at once: the tensor form of :class:`~torchrl_explore.worlds.Route`.

Each sub-env's world has its own padded route (see ``pack.py``); these functions project
positions onto it (arc length, for progress and laps) and find points along it (for "route"
starts), with the same conventions as ``Route.project`` / ``Route.point_at`` / ``Route.advance``
(tests compare them).
"""

from __future__ import annotations

import torch

from .pack import PackedWorlds


def project(packed: PackedWorlds, index: torch.Tensor, xy: torch.Tensor) -> torch.Tensor:
    """Arc length (N,) of the nearest route point to each position (N, 2) on world ``index`` (N,)."""
    start, direction = packed.route_start[index], packed.route_dir[index]  # (N, P, 2)
    length, cum, valid = packed.route_seg_len[index], packed.route_cum[index], packed.route_valid[index]
    rel = xy[:, None, :] - start
    t = torch.minimum((rel * direction).sum(-1).clamp(min=0), length)
    foot = start + t[..., None] * direction
    dist = torch.linalg.vector_norm(xy[:, None, :] - foot, dim=-1)
    best = torch.where(valid, dist, torch.inf).argmin(-1, keepdim=True)  # the first of equals, as numpy's
    return (cum + t).gather(-1, best)[:, 0]


def advance(packed: PackedWorlds, index: torch.Tensor, s_prev: torch.Tensor, s_new: torch.Tensor) -> torch.Tensor:
    """Signed arc length (N,) travelled from ``s_prev`` to ``s_new`` (the short way round on a loop)."""
    ds = s_new - s_prev
    total = packed.route_length[index]
    wrapped = torch.remainder(ds + total / 2, total) - total / 2
    return torch.where(packed.loop[index], wrapped, ds)


def point_at(packed: PackedWorlds, index: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """(x, y, heading) (N, 3) at arc lengths ``s`` (N,), wrapped on a loop, clamped otherwise."""
    total = packed.route_length[index]
    s = torch.where(packed.loop[index], torch.remainder(s, total), torch.minimum(s.clamp(min=0), total))
    cum, valid = packed.route_cum[index], packed.route_valid[index]
    last = valid.sum(-1, keepdim=True) - 1
    seg = torch.minimum((torch.where(valid, cum, torch.inf) <= s[:, None]).sum(-1, keepdim=True) - 1, last).clamp(min=0)
    start = packed.route_start[index].gather(1, seg[..., None].expand(-1, -1, 2))[:, 0]
    direction = packed.route_dir[index].gather(1, seg[..., None].expand(-1, -1, 2))[:, 0]
    along = s - cum.gather(-1, seg)[:, 0]
    xy = start + along[:, None] * direction
    return torch.cat([xy, torch.atan2(direction[:, 1:], direction[:, :1])], -1)
