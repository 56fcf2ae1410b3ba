"""Numba kernels for Vietoris-Rips persistent homology in dimensions 0 and 1 (Z/2).

Semantics follow ripser: distances are rounded to float32, the default threshold is the
enclosing radius ``min_i max_j d(i, j)`` (beyond it the complex is a cone, so nothing is
lost), edges with ``d <= threshold`` are in the complex, and pairs of zero persistence are
dropped.

Algorithm
---------
Edges are sorted by (float32 length, lexicographic index) with a stable radix sort and
the rank in that order is the filtration value used internally (a valid refinement of the
Rips filtration; the diagram, read back in lengths, is that of the Rips filtration).

* H0: Kruskal/union-find over the sorted edges; an edge joining two components kills a
  bar born at 0.
* H1: cohomology with clearing, as in ripser. Non-tree edges are reduced in decreasing
  order; the coboundary of edge ``e`` holds the triangles ``e + {v}``, and a triangle is
  keyed ``rank(max edge) << kb | (vertex opposite that edge)`` (``2**kb >= N``), so the
  pivot (the earliest triangle) is the smallest key. Most columns are *apparent pairs*: the smallest ``v``
  with both other edges earlier than ``e`` gives a triangle whose max edge is ``e``; that
  pivot cannot be owned yet, so the column is already reduced (zero persistence). That
  ``v`` is the lowest common bit of two per-vertex bitsets of the vertices joined to
  ``a`` (and to ``b``) by an edge earlier than ``e``; the columns run in decreasing rank,
  so each column first clears its own edge from the two bitsets (one AND per 64 vertices
  instead of a scan over them). When
  there is no such ``v``, one scan finds the smallest key; if no column owns it the
  column is reduced as well (ripser's *emergent pair*). Such columns are not stored.
  Only columns whose pivot is owned are reduced: while the pivot is owned by an earlier
  column, the coboundaries of that column's reduction-matrix entries are added (Z/2) to
  the working column, a bitmap over the triangle keys with a one-bit-per-word summary
  (adding an owner cancels the current pivot and sets only larger keys, so the next pivot
  is the next set bit), or a binary heap with cancelling repeated keys for complexes whose
  bitmap would be large. Only the reduction matrix columns (lists of edges) are kept,
  never the reduced coboundaries, which can fill in to thousands of triangles.

Measured on typical CSI windows (N ~ 120 points): ~99 % of the columns are apparent, and
the hot helpers return counts rather than arrays (returning an array from a numba
function costs reference counting per call, which makes the reduction 10x slower).
"""

from __future__ import annotations

import numpy as np
from numba import njit

INF_RANK = np.int64(2**62)  # rank of a pair that is not an edge of the complex (and of (v, v))
BITMAP_MAX_BITS = 1 << 26  # working columns as a bitmap over the triangle keys up to 8 MiB, else a heap
_DEBRUIJN = np.uint64(0x03F79D71B4CB0A89)
_DEBRUIJN_INDEX = np.zeros(64, dtype=np.int64)
for _i in range(64):
    _DEBRUIJN_INDEX[((1 << _i) * int(_DEBRUIJN) % (1 << 64)) >> 58] = _i


@njit(cache=True, nogil=True)
def _distances_from_columns(cols, offset, n, dim, stride):
    """(n, n) float32 distances of the points ``p_i = cols[offset + i + k*stride]``,
    k < dim (float64 sums over k in ascending order, then rounded). The inner loops run
    over the second point j, so they vectorise; the lower triangle is mirrored after."""
    out = np.zeros((n, n), dtype=np.float32)
    acc = np.empty(n, dtype=np.float64)
    for i in range(n):
        # slices starting at i + 1 with indices from 0: numba then knows no index is
        # negative, drops its wrap-around checks, and LLVM vectorises the loops
        m = n - i - 1
        a = acc[i + 1 :]
        a[:] = 0.0
        for k in range(dim):
            base = offset + k * stride
            xi = cols[base + i]
            seg = cols[base + i + 1 : base + n]
            for j in range(m):
                t = xi - seg[j]
                a[j] += t * t
        row = out[i, i + 1 :]
        for j in range(m):
            row[j] = np.float32(np.sqrt(a[j]))
    for i in range(n):
        for j in range(i):
            out[i, j] = out[j, i]
    return out


@njit(cache=True, nogil=True)
def pairwise_distances_f32(points):
    """(N, d) float64 points -> (N, N) float32 Euclidean distances (float64 sums, then rounded)."""
    n, d = points.shape
    cols = np.ascontiguousarray(points.T).ravel()  # coordinate k of point i at k*n + i
    return _distances_from_columns(cols, 0, n, d, n)


@njit(cache=True, nogil=True)
def embedding_distances_f32(series, start, n_points, dim, delay):
    """Distances of the delay embedding of ``series[start:]`` without materialising it.

    Point ``i`` is ``(series[start+i], series[start+i+delay], ..., series[start+i+(dim-1)*delay])``.
    """
    return _distances_from_columns(series, start, n_points, dim, delay)


@njit(cache=True, nogil=True)
def enclosing_radius(dist):
    n = dist.shape[0]
    r = np.float32(np.inf)
    for i in range(n):
        m = np.float32(0.0)
        for j in range(n):
            if dist[i, j] > m:
                m = dist[i, j]
        if m < r:
            r = m
    if n == 0:
        r = np.float32(0.0)
    return r


@njit(cache=True, nogil=True)
def _radix_argsort_u32(keys):
    """Stable argsort of uint32 keys: three LSD passes of 11 bits. The histograms of all
    three digits come from one read, and each pass moves (key, index) pairs, so every pass
    reads its input in order."""
    n = keys.shape[0]
    counts = np.zeros((3, 2048), dtype=np.int64)
    for i in range(n):
        k = keys[i]
        counts[0, k & 2047] += 1
        counts[1, (k >> 11) & 2047] += 1
        counts[2, k >> 22] += 1
    src_k = keys.copy()
    src_i = np.arange(n, dtype=np.int64)
    dst_k = np.empty(n, dtype=np.uint32)
    dst_i = np.empty(n, dtype=np.int64)
    for d in range(3):
        shift = 11 * d
        total = 0
        for bkt in range(2048):
            c = counts[d, bkt]
            counts[d, bkt] = total
            total += c
        for i in range(n):
            k = src_k[i]
            bkt = (k >> shift) & 2047
            pos = counts[d, bkt]
            counts[d, bkt] = pos + 1
            dst_k[pos] = k
            dst_i[pos] = src_i[i]
        src_k, dst_k = dst_k, src_k
        src_i, dst_i = dst_i, src_i
    return src_i


@njit(cache=True, nogil=True)
def _find(parent, x):
    root = x
    while parent[root] != root:
        root = parent[root]
    while parent[x] != root:
        nxt = parent[x]
        parent[x] = root
        x = nxt
    return root


@njit(cache=True, nogil=True)
def _hash_slot(keys, key, mask, shift):
    """Linear-probing slot of ``key`` (Fibonacci hashing: the product's high bits)."""
    h = np.int64((np.uint64(key) * np.uint64(11400714819323198485)) >> np.uint64(shift))
    while keys[h] != -1 and keys[h] != key:
        h = (h + 1) & mask
    return h


@njit(cache=True, nogil=True)
def _heap_push(heap, size, key):
    """Push ``key`` on the min-heap ``heap[:size]`` (the caller guarantees room); returns the size.
    Hot helpers return counts, never arrays: returning an array costs reference counting."""
    i = size
    while i > 0:
        parent = (i - 1) >> 1
        if heap[parent] <= key:
            break
        heap[i] = heap[parent]
        i = parent
    heap[i] = key
    return size + 1


@njit(cache=True, nogil=True)
def _room(arr, used, extra):
    """``arr`` grown (doubling) to hold at least ``used + extra`` entries."""
    if used + extra <= arr.shape[0]:
        return arr
    grown = np.empty(max(2 * arr.shape[0], used + extra), dtype=arr.dtype)
    grown[:used] = arr[:used]
    return grown


@njit(cache=True, nogil=True)
def _heap_pop(heap, size):
    """Remove the minimum of ``heap[:size]``; returns the new size."""
    size -= 1
    if size == 0:
        return 0
    last = heap[size]
    i = 0
    while True:
        c = 2 * i + 1
        if c >= size:
            break
        if c + 1 < size and heap[c + 1] < heap[c]:
            c += 1
        if heap[c] >= last:
            break
        heap[i] = heap[c]
        i = c
    heap[i] = last
    return size


@njit(cache=True, nogil=True)
def _coboundary_keys(a, b, r, rank, n, kb, keys):
    """keys[:count] = the keys of the triangles {a, b, v} in the complex (edge (a, b) has
    rank r; ``keys`` has room for n); returns count."""
    ra_row = rank[a]
    rb_row = rank[b]
    count = 0
    for v in range(n):
        ra = ra_row[v]
        rb = rb_row[v]
        if ra == INF_RANK or rb == INF_RANK or v == a or v == b:
            continue
        if ra < r and rb < r:
            keys[count] = (r << kb) | v
        elif ra > rb:
            keys[count] = (ra << kb) | b
        else:
            keys[count] = (rb << kb) | a
        count += 1
    return count


@njit(cache=True, nogil=True)
def _push_coboundary(heap, size, a, b, r, rank, n, kb, scratch):
    """Push the coboundary keys of edge (a, b) of rank r; ``heap`` must have room for ``n``
    more. Returns the size."""
    for i in range(_coboundary_keys(a, b, r, rank, n, kb, scratch)):
        size = _heap_push(heap, size, scratch[i])
    return size


@njit(cache=True, nogil=True)
def _xor_coboundary(bits, summary, touched, n_touched, a, b, r, rank, n, kb, scratch):
    """Add (Z/2) the coboundary of edge (a, b) of rank r to the bitmap column ``bits``
    (``summary`` has one bit per non-zero word of it); every key flipped is appended to
    ``touched`` (which must have room for ``n`` more; for clearing). Returns the count."""
    for i in range(_coboundary_keys(a, b, r, rank, n, kb, scratch)):
        key = scratch[i]
        w = key >> 6
        bits[w] ^= np.uint64(1) << np.uint64(key & 63)
        sbit = np.uint64(1) << np.uint64(w & 63)
        if bits[w] != 0:
            summary[w >> 6] |= sbit
        else:
            summary[w >> 6] &= ~sbit
        touched[n_touched] = key
        n_touched += 1
    return n_touched


@njit(cache=True, nogil=True)
def _lowest_bit(word):
    return _DEBRUIJN_INDEX[((word & (~word + np.uint64(1))) * _DEBRUIJN) >> np.uint64(58)]


@njit(cache=True, nogil=True)
def _next_set_bit(bits, summary, start):
    """The smallest set key >= ``start`` of the bitmap column, or -1 (two-level search)."""
    w = start >> 6
    if w >= bits.shape[0]:
        return -1
    word = bits[w] & ~((np.uint64(1) << np.uint64(start & 63)) - np.uint64(1))
    if word != 0:
        return w * 64 + _lowest_bit(word)
    w += 1
    sw = w >> 6
    if sw >= summary.shape[0]:
        return -1
    sword = summary[sw] & ~((np.uint64(1) << np.uint64(w & 63)) - np.uint64(1))
    while sword == 0:
        sw += 1
        if sw == summary.shape[0]:
            return -1
        sword = summary[sw]
    w = sw * 64 + _lowest_bit(sword)
    return w * 64 + _lowest_bit(bits[w])


@njit(cache=True, nogil=True)
def _lowest_common(x, y, n_words):
    """The lowest bit set in both bitsets (``n_words`` uint64 words each), or -1."""
    for k in range(n_words):
        w = x[k] & y[k]
        if w != 0:
            return k * 64 + _lowest_bit(w)
    return -1


@njit(cache=True, nogil=True)
def _smallest_cofacet(rank, a, b, r, n, kb):
    """The smallest key of the triangles {a, b, v} in the complex (edge (a, b) has rank r),
    or -1 when there is none, for a column that is not apparent (no v has both other
    edges earlier than r)."""
    ra_row = rank[a]
    rb_row = rank[b]
    best = np.int64(2**62)
    for v in range(n):
        ra = ra_row[v]
        rb = rb_row[v]
        if ra == INF_RANK or rb == INF_RANK or v == a or v == b:
            continue
        key = (ra << kb) | b if ra > rb else (rb << kb) | a
        if key < best:
            best = key
    return -1 if best == np.int64(2**62) else best


@njit(cache=True, nogil=True)
def _owner(key, kb, self_v, tkeys, towner, mask, shift):
    """The column owning pivot ``key``, or -1. A column whose pivot's largest edge is its
    own edge (apparent pairs: almost all of them) is recorded in ``self_v`` (indexed by
    that edge's rank, no hashing); every other owner is in the hash table."""
    rr = key >> kb
    if self_v[rr] == (key & ((np.int64(1) << kb) - 1)):
        return rr
    slot = _hash_slot(tkeys, key, mask, shift)
    return towner[slot] if tkeys[slot] == key else -1


@njit(cache=True, nogil=True)
def _claim(key, r, kb, self_v, tkeys, towner, mask, shift):
    """Record column ``r`` as the owner of pivot ``key`` (see :func:`_owner`)."""
    rr = key >> kb
    if rr == r:
        self_v[r] = key & ((np.int64(1) << kb) - 1)
        return
    slot = _hash_slot(tkeys, key, mask, shift)
    tkeys[slot] = key
    towner[slot] = r


@njit(cache=True, nogil=True)
def _heap_pivot(heap, size):
    """Cancel repeated minima (Z/2); return (pivot or -1 if the column is zero, size)."""
    while size > 0:
        top = heap[0]
        size = _heap_pop(heap, size)
        count = 1
        while size > 0 and heap[0] == top:
            size = _heap_pop(heap, size)
            count += 1
        if count & 1:
            size = _heap_push(heap, size, top)  # room: at least one entry was popped
            return top, size
    return -1, size


@njit(cache=True, nogil=True)
def _add_pair(h1, n1, birth, death):
    """Append (birth, death) to the H1 diagram buffer (grown by doubling); returns (h1, n1)."""
    if n1 == h1.shape[0]:
        g = np.empty((2 * n1, 2), dtype=np.float64)
        g[:n1] = h1[:n1]
        h1 = g
    h1[n1, 0] = birth
    h1[n1, 1] = death
    return h1, n1 + 1


@njit(cache=True, nogil=True)
def _append(arr, used, value):
    if used == arr.shape[0]:
        grown = np.empty(2 * used + 16, dtype=np.int64)
        grown[:used] = arr[:used]
        arr = grown
    arr[used] = value
    return arr, used + 1


@njit(cache=True, nogil=True)
def rips_diagrams(dist, threshold, maxdim, max_bitmap_bits=BITMAP_MAX_BITS):
    """H0 and H1 diagrams of the Rips filtration of a float32 distance matrix.

    ``threshold`` < 0 means "ripser's default": the enclosing radius. Columns that need a
    reduction use a bitmap over the triangle keys when it has at most ``max_bitmap_bits``
    bits, else a binary heap (same result). Returns
    ``(h0, h1)``, float64 arrays of shape (k, 2) with ``inf`` deaths for essential bars.
    """
    n = dist.shape[0]
    thr = enclosing_radius(dist) if threshold < 0 else np.float32(threshold)
    # --- edges in the complex, sorted by (length, lexicographic index)
    n_all = n * (n - 1) // 2
    ea = np.empty(n_all, dtype=np.int64)
    eb = np.empty(n_all, dtype=np.int64)
    keys = np.empty(n_all, dtype=np.uint32)
    n_edges = 0
    for i in range(n):
        for j in range(i + 1, n):
            d = dist[i, j]
            if d <= thr:
                ea[n_edges] = i
                eb[n_edges] = j
                keys[n_edges] = np.float32(d).view(np.uint32)
                n_edges += 1
    order = _radix_argsort_u32(keys[:n_edges])
    sa = np.empty(n_edges, dtype=np.int64)
    sb = np.empty(n_edges, dtype=np.int64)
    sd = np.empty(n_edges, dtype=np.float64)
    rank = np.full((n, n), INF_RANK, dtype=np.int64)
    for r in range(n_edges):
        e = order[r]
        a = ea[e]
        b = eb[e]
        sa[r] = a
        sb[r] = b
        sd[r] = np.float64(dist[a, b])
        rank[a, b] = r
        rank[b, a] = r
    # --- H0 by union-find
    parent = np.arange(n, dtype=np.int64)
    is_tree = np.zeros(n_edges, dtype=np.bool_)
    h0 = np.empty((n, 2), dtype=np.float64)
    n0 = 0
    merges = 0
    for r in range(n_edges):
        if merges == n - 1:
            break
        ra = _find(parent, sa[r])
        rb = _find(parent, sb[r])
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
            is_tree[r] = True
            merges += 1
            if sd[r] > 0.0:
                h0[n0, 0] = 0.0
                h0[n0, 1] = sd[r]
                n0 += 1
    for v in range(n):
        if _find(parent, v) == v:
            h0[n0, 0] = 0.0
            h0[n0, 1] = np.inf
            n0 += 1
    h0 = h0[:n0].copy()
    if maxdim < 1:
        return h0, np.empty((0, 2), dtype=np.float64)
    # --- H1 by reduction of the coboundary matrix, columns in decreasing rank
    size = 16
    hash_bits = 4
    while size < 2 * n_edges + 2:
        size *= 2
        hash_bits += 1
    mask = np.int64(size - 1)
    shift = 64 - hash_bits
    tkeys = np.full(size, -1, dtype=np.int64)
    kb = 1  # keys: (rank << kb) | vertex, 2**kb >= n
    while (np.int64(1) << kb) < n:
        kb += 1
    self_v = np.full(n_edges, -1, dtype=np.int64)  # pivots owned by their own edge's column
    towner = np.empty(size, dtype=np.int64)
    v_start = np.full(n_edges, -1, dtype=np.int64)  # -1: apparent column, V = {itself}
    v_len = np.zeros(n_edges, dtype=np.int64)
    v_pool = np.empty(256, dtype=np.int64)
    v_used = 0
    heap = np.empty(max(256, 4 * n), dtype=np.int64)
    use_bits = (n_edges << kb) <= max_bitmap_bits
    bits = np.zeros(((n_edges << kb) + 63) // 64 if use_bits else 1, dtype=np.uint64)
    summary = np.zeros((bits.shape[0] + 63) // 64, dtype=np.uint64)
    touched = np.empty(256, dtype=np.int64)
    cob = np.empty(n, dtype=np.int64)  # one coboundary's keys
    work_v = np.empty(64, dtype=np.int64)
    h1 = np.empty((16, 2), dtype=np.float64)
    n1 = 0
    # earlier[v] = bitset of the vertices u with rank(u, v) < r for the column r being
    # reduced: columns run in decreasing rank, so each column first drops its own edge
    n_words = (n + 63) >> 6
    earlier = np.zeros((n, n_words), dtype=np.uint64)
    for r in range(n_edges):
        a = sa[r]
        b = sb[r]
        earlier[a, b >> 6] |= np.uint64(1) << np.uint64(b & 63)
        earlier[b, a >> 6] |= np.uint64(1) << np.uint64(a & 63)
    for r in range(n_edges - 1, -1, -1):
        a = sa[r]
        b = sb[r]
        earlier[a, b >> 6] &= ~(np.uint64(1) << np.uint64(b & 63))
        earlier[b, a >> 6] &= ~(np.uint64(1) << np.uint64(a & 63))
        if is_tree[r]:
            continue
        # The pivot of the unreduced column is its smallest cofacet key. Apparent pair: the
        # smallest v with both other edges earlier than e (the lowest common bit of the
        # two bitsets) gives a triangle whose max edge is e, the smallest key possible;
        # its key cannot be owned yet (owners so far are later edges, whose pivots have
        # larger max-edge ranks). Otherwise one scan finds the smallest key; if no column
        # owns it the column is already reduced too (ripser's emergent pair) and only
        # owned pivots need a reduction.
        v = _lowest_common(earlier[a], earlier[b], n_words)
        if v >= 0:  # apparent: zero persistence, no pair
            self_v[r] = v
            continue
        piv = _smallest_cofacet(rank, a, b, r, n, kb)
        if piv >= 0 and _owner(piv, kb, self_v, tkeys, towner, mask, shift) < 0:  # emergent
            _claim(piv, r, kb, self_v, tkeys, towner, mask, shift)
            if sd[piv >> kb] > sd[r]:
                h1, n1 = _add_pair(h1, n1, sd[r], sd[piv >> kb])
            continue
        # Reduce. The working column is a bitmap (adding an owner's column cancels the
        # current pivot and only sets larger keys, so the next pivot is the next set bit)
        # or, for large complexes, a heap with cancelling repeated keys.
        n_t = 0
        size_h = 0
        if use_bits:
            touched = _room(touched, 0, n)
            n_t = _xor_coboundary(bits, summary, touched, n_t, a, b, r, rank, n, kb, cob)
        else:
            heap = _room(heap, 0, n)
            size_h = _push_coboundary(heap, size_h, a, b, r, rank, n, kb, cob)
        n_v = 0
        work_v, n_v = _append(work_v, n_v, r)
        while True:
            if piv < 0:  # reduced to zero: an essential class
                h1, n1 = _add_pair(h1, n1, sd[r], np.inf)
                break
            owner = _owner(piv, kb, self_v, tkeys, towner, mask, shift)
            if owner < 0:
                _claim(piv, r, kb, self_v, tkeys, towner, mask, shift)
                v_start[r] = v_used
                v_len[r] = n_v
                for k in range(n_v):
                    v_pool, v_used = _append(v_pool, v_used, work_v[k])
                if sd[piv >> kb] > sd[r]:
                    h1, n1 = _add_pair(h1, n1, sd[r], sd[piv >> kb])
                break
            # the owner's reduction-matrix entries: itself (a column stored without V) or its V
            lo, hi = (v_start[owner], v_start[owner] + v_len[owner]) if v_start[owner] >= 0 else (-1, 0)
            for k in range(lo, hi):
                u = owner if k < 0 else v_pool[k]
                if use_bits:
                    touched = _room(touched, n_t, n)
                    n_t = _xor_coboundary(bits, summary, touched, n_t, sa[u], sb[u], u, rank, n, kb, cob)
                else:
                    heap = _room(heap, size_h, n)
                    size_h = _push_coboundary(heap, size_h, sa[u], sb[u], u, rank, n, kb, cob)
                work_v, n_v = _append(work_v, n_v, u)
            if use_bits:
                piv = _next_set_bit(bits, summary, piv + 1)
            else:
                piv, size_h = _heap_pivot(heap, size_h)
        for k in range(n_t):  # clear the bitmap for the next column
            bits[touched[k] >> 6] = np.uint64(0)
            summary[touched[k] >> 12] = np.uint64(0)
    return h0, h1[:n1].copy()
