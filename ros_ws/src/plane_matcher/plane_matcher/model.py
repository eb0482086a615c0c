"""The wall model: the map's line segments with the two indexes the matcher needs (ROS-free).

* a spatial index (a k-d tree over points sampled along every segment) answers "which model
  segments pass within r of this point" and "the segments nearest to these points" in
  O(log N), so the cost of a local match does not grow with the size of the map;
* a pair table lists every ordered pair (i, j) of non-parallel model segments that lie
  within the matcher's pair spacing of each other, sorted by their line angle difference
  delta_ij = (phi_j - phi_i) mod pi, with their spacing range [d_min, d_max] and the
  intersection of their lines; a detected pair is looked up by a binary search on delta
  and a filter on spacing, so a global search never enumerates all model pairs."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from . import segments as sg
from .errors import PlaneMatcherError
from .segments import FloatArray, IntArray


@dataclass(frozen=True)
class ModelConfig:
    """How the model is indexed (built once per map)."""

    min_segment_length_m: float = 0.1
    """Model segments shorter than this are left out (too short to be seen as a plane)."""
    index_step_m: float = 0.5
    """Spacing of the points sampled along each segment for the spatial index."""
    pair_min_angle_rad: float = math.radians(40.0)
    """Pairs whose lines differ by less than this are not tabled."""
    pair_max_spacing_m: float = 6.5
    """Pairs farther apart than this (minimum segment distance) are not tabled."""
    pair_chunk_m: float = 2.0
    """Segments are cut into pieces of at most this length to find near pairs."""
    chain_gap_m: float = 1.0
    """Collinear segments separated by at most this gap form one chain: its extent is what
    a detected plane must lie within (a detector may merge coplanar walls across a door)."""
    collinear_angle_rad: float = math.radians(1.0)
    collinear_offset_m: float = 0.03


class WallModel:
    """The map's wall segments (in `map`), their line parameters and indexes."""

    def __init__(self, segments: FloatArray, config: ModelConfig | None = None) -> None:
        cfg = config or ModelConfig()
        self.config = cfg
        raw = sg.as_segments(segments)
        finite = np.isfinite(raw).all(axis=1)
        ok = finite & (sg.lengths(raw) >= cfg.min_segment_length_m)
        self.dropped = int((~ok).sum())
        segs = np.ascontiguousarray(raw[ok])
        if segs.shape[0] == 0:
            raise PlaneMatcherError(
                f"wall model: no usable segment (of {raw.shape[0]}, none finite and at least "
                f"{cfg.min_segment_length_m} m long)"
            )
        self.segs = segs
        self.n = int(segs.shape[0])
        self.a = segs[:, 0:2].copy()
        self.b = segs[:, 2:4].copy()
        self.length = sg.lengths(segs)
        self.dir = sg.directions(segs)
        self.normal = sg.normals(self.dir)
        self.offset = np.einsum("ij,ij->i", self.normal, self.a)  # line: n . p = c
        self.along0 = np.einsum("ij,ij->i", self.dir, self.a)  # u . a, start of the extent
        self.angle = sg.line_angles(segs)
        self.mid = sg.midpoints(segs)
        self._build_index()
        self._build_chains()
        self._build_pair_table()

    # ----------------------------------------------------------------- spatial index
    def _build_index(self) -> None:
        step = self.config.index_step_m
        k = np.maximum(2, np.ceil(self.length / step).astype(np.int64) + 1)
        seg_id = np.repeat(np.arange(self.n), k)
        # position of each sample along its segment, 0..1
        start = np.concatenate([[0], np.cumsum(k)[:-1]])
        f = (np.arange(int(k.sum())) - np.repeat(start, k)) / np.repeat(k - 1, k)
        self.sample_xy = self.a[seg_id] + f[:, None] * (self.b - self.a)[seg_id]
        self.sample_seg = seg_id
        self._sample_seg_pad = np.append(seg_id, -1).astype(np.int64)
        self.tree = cKDTree(self.sample_xy)
        lo = np.minimum(self.a, self.b).min(axis=0)
        hi = np.maximum(self.a, self.b).max(axis=0)
        self.bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    def near(self, xy: FloatArray, radius_m: float) -> IntArray:
        """Indices of the segments that pass within `radius_m` of the point `xy`."""
        r = float(radius_m) + 0.5 * self.config.index_step_m
        idx = self.tree.query_ball_point(np.asarray(xy, dtype=np.float64).reshape(2), r)
        if not idx:
            return np.zeros(0, dtype=np.int64)
        return np.unique(self.sample_seg[np.asarray(idx, dtype=np.int64)])

    def nearest(self, pts: FloatArray, k: int, max_dist_m: float) -> IntArray:
        """(P, k) indices of the segments owning the k sample points nearest to each of
        `pts` within `max_dist_m` (-1 where there are fewer)."""
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        kk = min(int(k), int(self.sample_xy.shape[0]))
        _, idx = self.tree.query(
            p, k=kk, distance_upper_bound=float(max_dist_m) + 0.5 * self.config.index_step_m
        )
        # a missing neighbour has index n_samples: the padded table maps it to -1
        idx = np.asarray(idx, dtype=np.int64).reshape(p.shape[0], kk)
        return np.asarray(self._sample_seg_pad[idx], dtype=np.int64)

    # ----------------------------------------------------------------- chains
    def _build_chains(self) -> None:
        """Chains of collinear segments with gaps of at most chain_gap_m (union-find);
        per segment the chain's extent along its own direction, relative to its start:
        [chain_lo, chain_hi] contains [0, L]."""
        cfg = self.config
        parent = np.arange(self.n)

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = int(parent[i])
            return i

        pairs = self.tree.query_pairs(cfg.chain_gap_m + cfg.index_step_m, output_type="ndarray")
        if pairs.shape[0]:
            si, sj = self.sample_seg[pairs[:, 0]], self.sample_seg[pairs[:, 1]]
            keep = si != sj
            pp = np.unique(np.stack([np.minimum(si, sj), np.maximum(si, sj)], 1)[keep], axis=0)
            i, j = pp[:, 0], pp[:, 1]
            par = np.abs(sg.line_angle_diff(self.angle[i], self.angle[j])) <= (
                cfg.collinear_angle_rad)
            i, j = i[par], j[par]
            off = np.maximum.reduce([
                np.abs(np.einsum("ij,ij->i", self.normal[i], self.a[j]) - self.offset[i]),
                np.abs(np.einsum("ij,ij->i", self.normal[i], self.b[j]) - self.offset[i]),
            ])
            col = off <= cfg.collinear_offset_m
            i, j = i[col], j[col]
            # gap along the common line: distance between the two intervals
            ti = np.zeros_like(i, dtype=np.float64)
            u = self.dir[i]
            ta = np.einsum("ij,ij->i", self.a[j] - self.a[i], u)
            tb = np.einsum("ij,ij->i", self.b[j] - self.a[i], u)
            lo, hi = np.minimum(ta, tb), np.maximum(ta, tb)
            gap = np.maximum(lo - self.length[i], ti - hi)
            for a, b in zip(i[gap <= cfg.chain_gap_m + 1e-9], j[gap <= cfg.chain_gap_m + 1e-9]):
                ra, rb = find(int(a)), find(int(b))
                if ra != rb:
                    parent[rb] = ra
        roots = np.array([find(k) for k in range(self.n)])
        self.chain = roots
        self.chain_lo = np.zeros(self.n)
        self.chain_hi = self.length.copy()
        for r in np.unique(roots):
            members = np.nonzero(roots == r)[0]
            if members.size < 2:
                continue
            pts = np.vstack([self.a[members], self.b[members]])
            for k in members:
                t = (pts - self.a[k]) @ self.dir[k]
                self.chain_lo[k] = min(0.0, float(t.min()))
                self.chain_hi[k] = max(float(self.length[k]), float(t.max()))
        # rows (n_x, n_y, c, u_x, u_y, u . a + chain_lo, chain length, u . a), one contiguous
        # row per quantity: `pack_t[:, k]` gathers every quantity of the segments k as
        # contiguous arrays (the matcher's hot loops)
        self.pack_t = np.ascontiguousarray(np.column_stack([
            self.normal, self.offset, self.dir, self.along0 + self.chain_lo,
            self.chain_hi - self.chain_lo, self.along0,
        ]).T)
        # (a_x, a_y, u_x, u_y, L) of each segment itself (not its chain), same layout: the
        # pair overlap test of the global search
        self.seg_t = np.ascontiguousarray(np.column_stack([self.a, self.dir, self.length]).T)

    # ----------------------------------------------------------------- pair table
    def _build_pair_table(self) -> None:
        cfg = self.config
        # chunks of at most pair_chunk_m: two segments within the spacing have chunk
        # centres within spacing + chunk length
        nchunk = np.maximum(1, np.ceil(self.length / cfg.pair_chunk_m).astype(np.int64))
        cid = np.repeat(np.arange(self.n), nchunk)
        start = np.concatenate([[0], np.cumsum(nchunk)[:-1]])
        f = (np.arange(int(nchunk.sum())) - np.repeat(start, nchunk) + 0.5) / np.repeat(
            nchunk, nchunk
        )
        centres = self.a[cid] + f[:, None] * (self.b - self.a)[cid]
        chunk_len = (self.length / nchunk)[cid]
        reach = cfg.pair_max_spacing_m + float(chunk_len.max())
        cp = cKDTree(centres).query_pairs(reach, output_type="ndarray")
        if cp.shape[0]:
            si, sj = cid[cp[:, 0]], cid[cp[:, 1]]
            keep = si != sj
            pairs = np.stack([np.minimum(si, sj), np.maximum(si, sj)], axis=1)[keep]
            pairs = np.unique(pairs, axis=0) if pairs.shape[0] else pairs
        else:
            pairs = np.zeros((0, 2), dtype=np.int64)
        i, j = pairs[:, 0], pairs[:, 1]
        dang = np.abs(sg.line_angle_diff(self.angle[j], self.angle[i]))
        ok = dang >= cfg.pair_min_angle_rad
        i, j = i[ok], j[ok]
        dmin = sg.segment_distances(self.segs[i], self.segs[j])
        ok = dmin <= cfg.pair_max_spacing_m
        i, j, dmin = i[ok], j[ok], dmin[ok]
        dmax = sg.max_endpoint_distances(self.segs[i], self.segs[j])
        x, _ = sg.line_intersections(self.a[i], self.dir[i], self.a[j], self.dir[j])
        # both orders: delta(i, j) = (phi_j - phi_i) mod pi, delta(j, i) = pi - delta(i, j)
        ii = np.concatenate([i, j])
        jj = np.concatenate([j, i])
        delta = np.mod(self.angle[jj] - self.angle[ii], math.pi)
        order = np.argsort(delta, kind="stable")
        self.pair_i = ii[order]
        self.pair_j = jj[order]
        self.pair_delta = delta[order]
        self.pair_dmin = np.concatenate([dmin, dmin])[order]
        self.pair_dmax = np.concatenate([dmax, dmax])[order]
        self.pair_x = np.concatenate([x, x])[order]

    @property
    def pair_count(self) -> int:
        """Number of ordered pairs in the table."""
        return int(self.pair_i.shape[0])

    def lookup_pairs(
        self, delta_rad: float, spacing_m: float, angle_tol_rad: float, spacing_tol_m: float
    ) -> IntArray:
        """Table rows whose angle difference is within `angle_tol_rad` of `delta_rad` and
        whose spacing range [d_min - tol, d_max + tol] contains `spacing_m` (a detected
        pair sees parts of the model segments, so its spacing lies in that range)."""
        rows, _ = self.lookup_pairs_many(np.array([delta_rad]), np.array([spacing_m]),
                                         angle_tol_rad, spacing_tol_m)
        return rows

    def lookup_pairs_many(
        self, delta_rad: FloatArray, spacing_m: FloatArray, angle_tol_rad: float,
        spacing_tol_m: float,
    ) -> tuple[IntArray, IntArray]:
        """`lookup_pairs` of Q detected pairs at once: the table rows of every pair, pair
        after pair (each in `lookup_pairs`'s order), and the pair q each row is for."""
        delta = np.asarray(delta_rad, dtype=np.float64).reshape(-1)
        spacing = np.asarray(spacing_m, dtype=np.float64).reshape(-1)
        lo = np.searchsorted(self.pair_delta, delta - angle_tol_rad).tolist()
        hi = np.searchsorted(self.pair_delta, delta + angle_tol_rad).tolist()
        rows_l, q_l = [], []
        for q in range(delta.size):  # each pair's rows are one slice of the sorted table
            a, b = lo[q], hi[q]
            if b <= a:
                continue
            sp = float(spacing[q])
            keep = (self.pair_dmin[a:b] - spacing_tol_m <= sp) & (
                sp <= self.pair_dmax[a:b] + spacing_tol_m)
            rows = a + np.flatnonzero(keep)
            rows_l.append(rows)
            q_l.append(np.full(rows.size, q, dtype=np.int64))
        if not rows_l:
            return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
        return (np.concatenate(rows_l).astype(np.int64, copy=False),
                np.concatenate(q_l))
