"""The Potts voxel labelling energy and its exact / alpha-expansion minimisation by min cut.

Conventions:
    * labels are column indices ``j`` into a data term ``unary[M, L]``: the cost of giving
      voxel ``v`` the label of column ``j`` (before the factor ``k``);
    * the energy of a labelling is ``E = k * sum_v unary[v, l_v] + sum_{(u,v) in N} w_uv
      [l_u != l_v]`` (Potts), N the 6- or 26-neighbour pairs of *occupied* voxels,
      ``w_uv = 1 / |u - v|`` in voxel units (1, 1/sqrt 2, 1/sqrt 3);
    * two labels: one exact min cut; three or more: alpha-expansion (PyMaxflow).

``PottsStage`` is the base of the segmenters that minimise this energy; it declares the
energy's and the solver's parameters once.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Literal

import maxflow
import numpy as np

from framework.errors import ConfigError
from framework.stages import SegmentationStage

# --------------------------------------------------------------------------- grid graph


def neighbour_offsets(neighbourhood: int) -> tuple[np.ndarray, np.ndarray]:
    """Half of the 6- or 26-neighbourhood (each unordered pair once) and the Potts
    weights 1/|offset| in voxel units.

    Returns:
        offsets [K,3] int (K = 3 or 13) and weights [K].
    """
    if neighbourhood == 6:
        offs = np.eye(3, dtype=np.int64)
    elif neighbourhood == 26:
        offs = np.array(
            [o for o in itertools.product((-1, 0, 1), repeat=3) if o > (0, 0, 0)],
            dtype=np.int64,
        )
    else:
        raise ConfigError(f"neighbourhood must be 6 or 26, got {neighbourhood!r}")
    return offs, 1.0 / np.linalg.norm(offs, axis=1)


def check_neighbourhood(neighbourhood: int) -> int:
    """``neighbourhood`` as an int; ConfigError unless it is 6 or 26."""
    neighbour_offsets(int(neighbourhood))
    return int(neighbourhood)


@dataclass
class VoxelGrid:
    """The occupied voxels' bounding box, padded by one empty cell on every side, and
    the occupied neighbour pairs.

    The padding makes every neighbour of an occupied voxel an in-bounds cell, so the
    pairs are found by one gather per offset over the M voxels (O(M), not O(box)).

    Attributes:
        shape: (X,Y,Z) of the padded box.
        keys: [M] flat (C-order) index of each occupied voxel in the padded box.
        offsets: [K,3] neighbour offsets (half neighbourhood); weights [K] Potts weights.
        pairs_u, pairs_v: [E] voxel indices (into the M occupied voxels) of every occupied
            neighbour pair (v = u + offset), grouped by offset; pairs_w [E] Potts weight.
        blocks: [K+1] start of each offset's group in the pair arrays.
    """

    shape: tuple[int, int, int]
    keys: np.ndarray
    offsets: np.ndarray
    weights: np.ndarray
    pairs_u: np.ndarray
    pairs_v: np.ndarray
    pairs_w: np.ndarray
    blocks: np.ndarray

    @classmethod
    def build(cls, indices: np.ndarray, neighbourhood: int, kernels: str = "numpy"
              ) -> VoxelGrid:
        """The grid of voxel indices [M,3] (M >= 1); ``kernels="numba"``: by the compiled
        ``plugins.segmentation.kernels.neighbour_pairs`` (the same arrays)."""
        if kernels == "numba":
            from plugins.segmentation.kernels import neighbour_pairs

            offsets, weights = neighbour_offsets(neighbourhood)
            shape, keys, u, v, w, blocks = neighbour_pairs(
                np.ascontiguousarray(np.asarray(indices).reshape(-1, 3)), offsets, weights)
            return cls(tuple(int(s) for s in shape), keys, offsets, weights, u, v, w, blocks)
        # [3,M] layout: numpy's axis-0 reductions over an [M,3] array are slow
        it = np.ascontiguousarray(np.asarray(indices).reshape(-1, 3).T, dtype=np.int64)
        lo, hi = it.min(axis=1), it.max(axis=1)
        shape = tuple(int(s) for s in hi - lo + 3)
        strides = np.array([shape[1] * shape[2], shape[2], 1], dtype=np.int64)
        keys = (it[0] - (lo[0] - 1)) * strides[0] + (it[1] - (lo[1] - 1)) * strides[1] \
            + (it[2] - (lo[2] - 1))
        lin = np.full(int(np.prod(shape)), -1, dtype=np.int64)  # voxel index per cell
        lin[keys] = np.arange(len(keys))
        offsets, weights = neighbour_offsets(neighbourhood)
        us, vs, ws, blocks = [], [], [], [0]
        for off, w in zip(offsets, weights, strict=True):
            nb = lin[keys + int(off @ strides)]
            ok = nb >= 0
            us.append(np.flatnonzero(ok))
            vs.append(nb[ok])
            ws.append(np.full(len(vs[-1]), w))
            blocks.append(blocks[-1] + len(vs[-1]))
        return cls(shape, keys, offsets, weights, np.concatenate(us), np.concatenate(vs),
                   np.concatenate(ws), np.asarray(blocks))

    def __len__(self) -> int:
        return len(self.keys)

    def scatter(self, values: np.ndarray, fill: float = 0.0) -> np.ndarray:
        """Per-voxel values [M] -> dense padded box [X,Y,Z] (``fill`` in empty cells)."""
        out = np.full(int(np.prod(self.shape)), fill, dtype=np.asarray(values).dtype)
        out[self.keys] = values
        return out.reshape(self.shape)

    def gather(self, grid: np.ndarray) -> np.ndarray:
        """Dense padded box [X,Y,Z] -> per-voxel values [M]."""
        return grid.reshape(-1)[self.keys]

    def num_pairs(self) -> int:
        return len(self.pairs_w)

    def smoothness(self, labels: np.ndarray) -> float:
        """H(X) = sum over occupied neighbour pairs of w_uv [l_u != l_v]; labels [M]."""
        labels = np.asarray(labels)
        return float(self.pairs_w[labels[self.pairs_u] != labels[self.pairs_v]].sum())


def potts_energy(
    grid: VoxelGrid, unary: np.ndarray, labels: np.ndarray, k: float, kernels: str = "numpy"
) -> float:
    """E = k * sum_v unary[v, labels[v]] + H(labels); labels [M] are column indices.
    ``kernels="numba"``: by ``plugins.segmentation.kernels.potts_energy`` (same bits)."""
    labels = np.asarray(labels, dtype=np.int64)
    if len(labels) == 0:
        return 0.0
    if kernels == "numba":
        from plugins.segmentation.kernels import potts_energy as compiled

        return float(compiled(grid.pairs_u, grid.pairs_v, grid.pairs_w,
                              np.ascontiguousarray(unary, dtype=np.float64), labels, float(k)))
    data = float(unary[np.arange(len(labels)), labels].sum())
    return k * data + grid.smoothness(labels)


# --------------------------------------------------------------------------- solvers

BUILDERS = ("grid", "pairs")
"""How the flow graph is built: ``grid`` = PyMaxflow's grid functions over the bounding
box (one ``add_grid_edges`` call per neighbour offset, weights masked to occupied pairs;
empty cells become isolated nodes), ``pairs`` = one vectorised ``add_edges`` call over
the occupied pairs only (same graph without the empty cells, faster when the box is
sparse). Both give the same cut."""


def check_builder(builder: str) -> str:
    """``builder``; ConfigError unless it is one of ``BUILDERS``."""
    if builder not in BUILDERS:
        raise ConfigError(f"graph must be one of {', '.join(BUILDERS)}, got {builder!r}")
    return builder


def _structure(off: np.ndarray) -> np.ndarray:
    s = np.zeros((3, 3, 3))
    s[tuple(np.asarray(off) + 1)] = 1.0
    return s


def _new_graph(grid: VoxelGrid, builder: str):
    """Empty flow graph with one node per voxel (``pairs``) or per box cell (``grid``)."""
    g = maxflow.Graph[float]()
    if builder == "grid":
        return g, g.add_grid_nodes(grid.shape)
    return g, g.add_nodes(len(grid))


def _add_pair_edges(
    g, ids, grid: VoxelGrid, builder: str, cap_uv: np.ndarray, cap_vu: np.ndarray | None
) -> None:
    """Add the edges of all occupied pairs: capacity u->v ``cap_uv`` [E] and v->u
    ``cap_vu`` [E] (None: the same as ``cap_uv``)."""
    if builder == "pairs":
        g.add_edges(grid.pairs_u, grid.pairs_v, cap_uv, cap_uv if cap_vu is None else cap_vu)
        return
    for i, off in enumerate(grid.offsets):
        lo, hi = grid.blocks[i], grid.blocks[i + 1]
        u_keys = grid.keys[grid.pairs_u[lo:hi]]
        # add_grid_edges gives edge u->u+off the weight stored at u (times the
        # structure); it is zero unless u AND u+off are occupied, so the empty cells of
        # the box carry neither capacity nor cost
        fwd = np.zeros(grid.shape)
        fwd.reshape(-1)[u_keys] = cap_uv[lo:hi]
        g.add_grid_edges(ids, weights=fwd, structure=_structure(off),
                         symmetric=cap_vu is None)
        if cap_vu is not None and np.any(cap_vu[lo:hi]):
            back = np.zeros(grid.shape)  # edge v->v-off, weight stored at v
            back.reshape(-1)[grid.keys[grid.pairs_v[lo:hi]]] = cap_vu[lo:hi]
            g.add_grid_edges(ids, weights=back, structure=_structure(-off), symmetric=False)


def _add_unary(g, ids, grid: VoxelGrid, builder: str, cost0: np.ndarray,
               cost1: np.ndarray) -> None:
    """Terminal edges: a node in the sink segment (x=1) cuts its source edge, so the
    source capacity is ``cost1`` [M] and the sink capacity ``cost0`` [M]."""
    if builder == "pairs":
        g.add_grid_tedges(ids, cost1, cost0)
    else:
        g.add_grid_tedges(ids, grid.scatter(cost1), grid.scatter(cost0))


def _segments(g, ids, grid: VoxelGrid, builder: str) -> np.ndarray:
    seg = g.get_grid_segments(ids)
    return grid.gather(seg) if builder == "grid" else seg


def binary_cut(
    grid: VoxelGrid, cost0: np.ndarray, cost1: np.ndarray, builder: str = "grid"
) -> np.ndarray:
    """Exact min of sum_v cost_{x_v}(v) + H(x) over x in {0,1}^M with one min cut.

    Returns x [M] bool (True = label 1).
    """
    g, ids = _new_graph(grid, builder)
    _add_pair_edges(g, ids, grid, builder, grid.pairs_w, None)
    _add_unary(g, ids, grid, builder, cost0, cost1)
    g.maxflow()
    return _segments(g, ids, grid, builder)


def expansion_move(
    grid: VoxelGrid, unary_k: np.ndarray, labels: np.ndarray, alpha: int,
    builder: str = "grid",
) -> np.ndarray:
    """Best labelling within one alpha-expansion of ``labels`` (column indices [M]).

    Each voxel keeps its label (x=0) or takes ``alpha`` (x=1). A Potts pair term with
    A=E00, B=E01, C=E10, D=E11=0 equals A + (C-A) x_u - C x_v + (B+C-A)(1-x_u) x_v, and
    B+C-A >= 0 (Potts is a metric), so the move is one exact min cut.
    """
    m = len(labels)
    u, v, w = grid.pairs_u, grid.pairs_v, grid.pairs_w
    lu, lv = labels[u], labels[v]
    a = w * (lu != lv)
    b = w * (lu != alpha)
    c = w * (lv != alpha)
    # net[v] = cost(x=1) - cost(x=0); constants of the energy do not matter to the cut
    net = unary_k[:, alpha] - unary_k[np.arange(m), labels]
    net += np.bincount(u, weights=c - a, minlength=m) - np.bincount(v, weights=c, minlength=m)
    g, ids = _new_graph(grid, builder)
    _add_pair_edges(g, ids, grid, builder, b + c - a, np.zeros_like(w))
    _add_unary(g, ids, grid, builder, np.maximum(-net, 0.0), np.maximum(net, 0.0))
    g.maxflow()
    x = _segments(g, ids, grid, builder)
    out = labels.copy()
    out[x] = alpha
    return out


def minimise_potts(
    grid: VoxelGrid,
    unary: np.ndarray,
    k: float,
    columns: np.ndarray,
    max_sweeps: int = 5,
    builder: str = "grid",
    kernels: str = "numpy",
) -> np.ndarray:
    """Minimise E = k*G + H over labels restricted to ``columns`` of ``unary`` [M,P].

    One label: everything takes it. Two: one exact min cut. More: alpha-expansion
    sweeps from the data-term argmin until a sweep lowers E no further (at most
    ``max_sweeps``); the result is a local minimum within a factor 2 of the optimum.

    Returns:
        labels [M] column indices into ``unary``.
    """
    m = unary.shape[0]
    columns = np.asarray(columns, dtype=np.int64)
    if len(columns) == 0:
        raise ValueError("minimise_potts needs at least one label")
    if len(columns) == 1 or m == 0:
        return np.full(m, columns[0], dtype=np.int64)
    if len(columns) == 2:
        a, b = columns
        x = binary_cut(grid, k * unary[:, a], k * unary[:, b], builder)
        return np.where(x, b, a).astype(np.int64)
    sub = k * unary[:, columns]
    labels = np.argmin(sub, axis=1).astype(np.int64)
    best = potts_energy(grid, sub, labels, 1.0, kernels)
    for _ in range(max_sweeps):
        improved = False
        for alpha in range(len(columns)):
            cand = expansion_move(grid, sub, labels, alpha, builder)
            e = potts_energy(grid, sub, cand, 1.0, kernels)
            if e < best - 1e-9 * max(1.0, abs(best)):
                labels, best, improved = cand, e, True
        if not improved:
            break
    return columns[labels]


# --------------------------------------------------------------------------- base class


class PottsStage(SegmentationStage):
    """Base of the Potts-energy segmenters (graph_cut, temporal): the parameters of the
    energy and its minimisation, declared once (a plugin forwards them with ``**potts``).

    Args:
        k: weight of the data term against the smoothness term (> 0).
        eps: distance floor of the inverse-distance data term, metres (> 0).
        neighbourhood: 6 or 26 voxel neighbours in the smoothness term.
        max_sweeps: alpha-expansion sweeps for three or more people.
        graph: ``pairs`` (one vectorised add_edges over the occupied pairs) or ``grid``
            (PyMaxflow grid functions over the bounding box); same cut.
        kernels: "numba" (data term, neighbour graph and energy by the compiled
            ``plugins.segmentation.kernels``, same bits) or "numpy" (the reference).
    """

    requires = ("volume", "blobs")

    #: plugin name in error messages
    plugin = "segmentation"

    def __init__(self, *, k: float = 0.05, eps: float = 0.02,
                 neighbourhood: Literal[6, 26] = 6, max_sweeps: int = 5,
                 graph: Literal["grid", "pairs"] = "pairs",
                 kernels: Literal["numba", "numpy"] = "numba") -> None:
        super().__init__()
        if not k > 0:
            raise ConfigError(f"{self.plugin}: k must be > 0, got {k}")
        if not eps > 0:
            raise ConfigError(f"{self.plugin}: eps must be > 0 metres, got {eps}")
        if int(max_sweeps) < 1:
            raise ConfigError(f"{self.plugin}: max_sweeps must be >= 1, got {max_sweeps}")
        self.k = float(k)
        self.eps = float(eps)
        self.neighbourhood = check_neighbourhood(neighbourhood)
        self.max_sweeps = int(max_sweeps)
        self.graph = check_builder(graph)
        if kernels not in ("numba", "numpy"):
            raise ConfigError(f"{self.plugin}: kernels must be numba or numpy, got {kernels!r}")
        self.kernels = kernels
