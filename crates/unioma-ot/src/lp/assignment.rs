//! Dense linear assignment by the Jonker–Volgenant method (1987): column reduction (or, from
//! `AUCTION_MIN` (32) rows on, an epsilon-scaling auction), two rounds of augmenting row
//! reduction, then shortest augmenting paths with the bucketed Dijkstra that only re-prices
//! the columns it settled. Warm-startable from the duals and assignment of a previous solve,
//! which is what Frank–Wolfe needs when the cost moves a little. The result is exact: the
//! final duals certify optimality (`u_i + v_j <= c_ij`, equality on the assignment).
//!
//! Used as the LP of Frank–Wolfe when both sides have `n` points of mass `1/n`: the optimal
//! vertex of the transport polytope is then a permutation.

const NONE: usize = usize::MAX;

/// How a solve starts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Start {
    /// From scratch.
    Cold,
    /// From the previous solve's column duals and assignment, as they are.
    Duals,
    /// From the previous assignment, with each column re-priced so that its previous row is
    /// exactly as tight as it was: best when the cost changed by a step of the same
    /// Frank–Wolfe sequence.
    Repriced,
}

/// Above this size a solve starts with an auction instead of column reduction.
pub const AUCTION_MIN: usize = 32;

/// `max_j |c_j|`.
fn max_abs(c: &[f64]) -> f64 {
    let mut m = [0.0f64; 8];
    let chunks = c.chunks_exact(8);
    let rest = chunks.remainder();
    for ch in chunks {
        for t in 0..8 {
            let a = ch[t].abs();
            if a > m[t] {
                m[t] = a;
            }
        }
    }
    rest.iter()
        .fold(m.iter().fold(0.0f64, |a, &b| a.max(b)), |a, &b| {
            a.max(b.abs())
        })
}

/// `top2_lanes` and `reduced_min_lanes` compiled for AVX2 when the CPU has it (the crate
/// targets baseline x86-64); AVX-512 has its own intrinsics versions.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn top2_avx2(row: &[f64], v: &[f64]) -> (f64, usize, f64) {
    top2_lanes(row, v)
}

/// One 16-column step of the AVX-512 top-two scan of `row` (two sets of eight lanes: minima
/// `m1`, runners-up `m2`, argmin `ix`), at columns `j..j + 16` with lane indices `jv`.
#[cfg(target_arch = "x86_64")]
macro_rules! top2_step {
    ($rp:expr, $va:expr, $vb:expr, $j:expr, $ja:expr, $jb:expr, $s:expr) => {{
        let ra = _mm512_sub_pd(_mm512_loadu_pd($rp.add($j)), $va);
        let rb = _mm512_sub_pd(_mm512_loadu_pd($rp.add($j + 8)), $vb);
        $s.1 = _mm512_min_pd($s.1, _mm512_max_pd(ra, $s.0));
        $s.4 = _mm512_min_pd($s.4, _mm512_max_pd(rb, $s.3));
        let ma = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(ra, $s.0);
        let mb = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(rb, $s.3);
        $s.2 = _mm512_mask_blend_epi64(ma, $s.2, $ja);
        $s.5 = _mm512_mask_blend_epi64(mb, $s.5, $jb);
        $s.0 = _mm512_min_pd($s.0, ra);
        $s.3 = _mm512_min_pd($s.3, rb);
    }};
}

#[cfg(target_arch = "x86_64")]
type Top2Lanes = (
    std::arch::x86_64::__m512d,
    std::arch::x86_64::__m512d,
    std::arch::x86_64::__m512i,
    std::arch::x86_64::__m512d,
    std::arch::x86_64::__m512d,
    std::arch::x86_64::__m512i,
);

/// Merges the lanes of a [`top2_step`] scan, then the scalar tail `body..`.
///
/// # Safety
/// The CPU must have AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn top2_finish(s: Top2Lanes, row: &[f64], v: &[f64], body: usize) -> (f64, usize, f64) {
    use std::arch::x86_64::*;
    let (a1, a2, ia, b1, b2, ib) = s;
    // Merge (min, runner-up, argmin) of lane pairs: first the two sets, then a butterfly over
    // the eight lanes (halves, quarters, neighbours), after which every lane holds the result.
    // One tree for all three keeps the latency of each bid short.
    macro_rules! merge {
        ($m1:expr, $m2:expr, $ix:expr, $s1:expr, $s2:expr, $si:expr) => {{
            let lt = _mm512_cmp_pd_mask::<_CMP_LT_OQ>($s1, $m1);
            (
                _mm512_min_pd($m1, $s1),
                _mm512_min_pd(_mm512_max_pd($m1, $s1), _mm512_min_pd($m2, $s2)),
                _mm512_mask_blend_epi64(lt, $ix, $si),
            )
        }};
    }
    let (mut m1, mut m2, mut ix) = merge!(a1, a2, ia, b1, b2, ib);
    let (s1, s2, si) = (
        _mm512_shuffle_f64x2::<0b01_00_11_10>(m1, m1),
        _mm512_shuffle_f64x2::<0b01_00_11_10>(m2, m2),
        _mm512_shuffle_i64x2::<0b01_00_11_10>(ix, ix),
    );
    (m1, m2, ix) = merge!(m1, m2, ix, s1, s2, si);
    let (s1, s2, si) = (
        _mm512_shuffle_f64x2::<0b10_11_00_01>(m1, m1),
        _mm512_shuffle_f64x2::<0b10_11_00_01>(m2, m2),
        _mm512_shuffle_i64x2::<0b10_11_00_01>(ix, ix),
    );
    (m1, m2, ix) = merge!(m1, m2, ix, s1, s2, si);
    let (s1, s2, si) = (
        _mm512_permute_pd::<0b0101_0101>(m1),
        _mm512_permute_pd::<0b0101_0101>(m2),
        _mm512_castpd_si512(_mm512_permute_pd::<0b0101_0101>(_mm512_castsi512_pd(ix))),
    );
    (m1, m2, ix) = merge!(m1, m2, ix, s1, s2, si);
    let mut w1 = _mm512_cvtsd_f64(m1);
    let mut w2 = _mm512_cvtsd_f64(m2);
    let mut j1 = _mm_cvtsi128_si64(_mm512_castsi512_si128(ix)) as usize;
    for j in body..row.len().min(v.len()) {
        let r = row[j] - v[j];
        if r < w1 {
            w2 = w1;
            w1 = r;
            j1 = j;
        } else if r < w2 {
            w2 = r;
        }
    }
    (w1, j1, w2)
}

/// [`top2`] with AVX-512 intrinsics: two accumulator sets of eight lanes (so two min chains
/// overlap) with the argmin kept in integer lanes by a masked blend: twice as fast as the
/// portable lanes, which LLVM shuffles across registers or spills to the stack.
///
/// # Safety
/// The CPU must have AVX-512F. The unaligned loads read `row[j..j + 16]` and `v[j..j + 16]`
/// only for `j + 16 <= min(row.len(), v.len())`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn top2_avx512(row: &[f64], v: &[f64]) -> (f64, usize, f64) {
    use std::arch::x86_64::*;
    let n = row.len().min(v.len());
    let body = n - n % 16;
    let inf = _mm512_set1_pd(f64::INFINITY);
    let zero = _mm512_setzero_si512();
    let mut s: Top2Lanes = (inf, inf, zero, inf, inf, zero);
    let step = _mm512_set1_epi64(16);
    let mut ja = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
    let mut jb = _mm512_setr_epi64(8, 9, 10, 11, 12, 13, 14, 15);
    let (rp, vp) = (row.as_ptr(), v.as_ptr());
    let mut j = 0;
    while j < body {
        let (va, vb) = (_mm512_loadu_pd(vp.add(j)), _mm512_loadu_pd(vp.add(j + 8)));
        top2_step!(rp, va, vb, j, ja, jb, s);
        ja = _mm512_add_epi64(ja, step);
        jb = _mm512_add_epi64(jb, step);
        j += 16;
    }
    top2_finish(s, row, v, body)
}

/// [`top2`] of two rows in one pass over `v` (the auction bids for two rows at once: the two
/// independent scans overlap, where one row's scan waits on the previous bid's price).
///
/// # Safety
/// As [`top2_avx512`], for both rows.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn top2_pair_avx512(r0: &[f64], r1: &[f64], v: &[f64]) -> [(f64, usize, f64); 2] {
    use std::arch::x86_64::*;
    let n = r0.len().min(r1.len()).min(v.len());
    let body = n - n % 16;
    let inf = _mm512_set1_pd(f64::INFINITY);
    let zero = _mm512_setzero_si512();
    let mut s: Top2Lanes = (inf, inf, zero, inf, inf, zero);
    let mut t: Top2Lanes = s;
    let step = _mm512_set1_epi64(16);
    let mut ja = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
    let mut jb = _mm512_setr_epi64(8, 9, 10, 11, 12, 13, 14, 15);
    let (p0, p1, vp) = (r0.as_ptr(), r1.as_ptr(), v.as_ptr());
    let mut j = 0;
    while j < body {
        let (va, vb) = (_mm512_loadu_pd(vp.add(j)), _mm512_loadu_pd(vp.add(j + 8)));
        top2_step!(p0, va, vb, j, ja, jb, s);
        top2_step!(p1, va, vb, j, ja, jb, t);
        ja = _mm512_add_epi64(ja, step);
        jb = _mm512_add_epi64(jb, step);
        j += 16;
    }
    [top2_finish(s, r0, v, body), top2_finish(t, r1, v, body)]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn reduced_min_avx2(row: &[f64], v: &[f64]) -> f64 {
    reduced_min_lanes(row, v)
}

/// [`reduced_min`] with AVX-512 intrinsics, four independent min chains.
///
/// # Safety
/// The CPU must have AVX-512F. The loads read `row[j..j + 32]` and `v[j..j + 32]` only for
/// `j + 32 <= min(row.len(), v.len())`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn reduced_min_avx512(row: &[f64], v: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let n = row.len().min(v.len());
    let body = n - n % 32;
    let mut m = [_mm512_set1_pd(f64::INFINITY); 4];
    let (rp, vp) = (row.as_ptr(), v.as_ptr());
    let mut j = 0;
    while j < body {
        for (t, acc) in m.iter_mut().enumerate() {
            let k = j + 8 * t;
            let r = _mm512_sub_pd(_mm512_loadu_pd(rp.add(k)), _mm512_loadu_pd(vp.add(k)));
            *acc = _mm512_min_pd(*acc, r);
        }
        j += 32;
    }
    let m = _mm512_min_pd(_mm512_min_pd(m[0], m[1]), _mm512_min_pd(m[2], m[3]));
    let mut out = _mm512_reduce_min_pd(m);
    for j in body..n {
        out = out.min(row[j] - v[j]);
    }
    out
}

/// The smallest and second smallest `row_j - v_j`, with the index of the smallest (the
/// auction's and ARR's inner loop).
#[inline]
fn top2(row: &[f64], v: &[f64]) -> (f64, usize, f64) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the feature the function is compiled for.
            return unsafe { top2_avx512(row, v) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above.
            return unsafe { top2_avx2(row, v) };
        }
    }
    top2_lanes(row, v)
}

/// [`top2`] of two rows against the same `v`.
#[inline]
fn top2_pair(r0: &[f64], r1: &[f64], v: &[f64]) -> [(f64, usize, f64); 2] {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the feature the function is compiled for.
            return unsafe { top2_pair_avx512(r0, r1, v) };
        }
    }
    [top2(r0, v), top2(r1, v)]
}

/// `min_j (row_j - v_j)`.
#[inline]
fn reduced_min(row: &[f64], v: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the feature the function is compiled for.
            return unsafe { reduced_min_avx512(row, v) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: as above.
            return unsafe { reduced_min_avx2(row, v) };
        }
    }
    reduced_min_lanes(row, v)
}

/// [`top2`] in eight branch-free lanes, so that it vectorises.
#[inline(always)]
fn top2_lanes(row: &[f64], v: &[f64]) -> (f64, usize, f64) {
    const L: usize = 8;
    let mut m1 = [f64::INFINITY; L];
    let mut m2 = [f64::INFINITY; L];
    let mut i1 = [0usize; L];
    let chunks = row.len() / L;
    for c in 0..chunks {
        let (rc, vc) = (&row[c * L..c * L + L], &v[c * L..c * L + L]);
        for t in 0..L {
            let r = rc[t] - vc[t];
            let lt = r < m1[t];
            let hi = if lt { m1[t] } else { r };
            m2[t] = if hi < m2[t] { hi } else { m2[t] };
            i1[t] = if lt { c * L + t } else { i1[t] };
            m1[t] = if lt { r } else { m1[t] };
        }
    }
    let (mut w1, mut j1, mut w2) = (f64::INFINITY, 0usize, f64::INFINITY);
    let mut merge = |r: f64, j: usize, second: f64| {
        if r < w1 {
            w2 = w1.min(second);
            w1 = r;
            j1 = j;
        } else {
            w2 = w2.min(r);
        }
    };
    for t in 0..L {
        merge(m1[t], i1[t], m2[t]);
    }
    for j in chunks * L..row.len() {
        merge(row[j] - v[j], j, f64::INFINITY);
    }
    (w1, j1, w2)
}

/// [`reduced_min`] in eight lanes, so that it vectorises.
#[inline(always)]
fn reduced_min_lanes(row: &[f64], v: &[f64]) -> f64 {
    let mut m = [f64::INFINITY; 8];
    let (rc, vc) = (row.chunks_exact(8), v.chunks_exact(8));
    let (rr, vr) = (rc.remainder(), vc.remainder());
    for (a, b) in rc.zip(vc) {
        for t in 0..8 {
            let r = a[t] - b[t];
            if r < m[t] {
                m[t] = r;
            }
        }
    }
    let mut out = m.iter().fold(f64::INFINITY, |a, &b| a.min(b));
    for (a, b) in rr.iter().zip(vr) {
        out = out.min(a - b);
    }
    out
}

/// Reusable solver state: duals and scratch for one size.
#[derive(Debug, Default, Clone)]
pub struct Assignment {
    n: usize,
    /// Column duals; row duals are implicit (`u_i = c_{i,x_i} - v_{x_i}`).
    v: Vec<f64>,
    /// Column assigned to each row.
    x: Vec<usize>,
    /// Row assigned to each column.
    y: Vec<usize>,
    d: Vec<f64>,
    pred: Vec<usize>,
    collist: Vec<usize>,
    u: Vec<f64>,
    has_duals: bool,
}

impl Assignment {
    /// A solver with no duals yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the duals, so the next solve starts cold.
    pub fn reset(&mut self) {
        self.has_duals = false;
    }

    /// Column duals of the last solve (`u_i + v_j <= c_ij`, equality on the assignment).
    pub fn column_duals(&self) -> &[f64] {
        &self.v
    }

    /// Row duals of the last solve.
    pub fn row_duals(&self) -> &[f64] {
        &self.u
    }

    /// Minimises `sum_i cost[i, sigma(i)]` over permutations of a row-major `n×n` cost of
    /// finite values, started as `start` says (a warm start needs a previous solve of the same
    /// size, else it is cold). Returns `sigma` (row -> column).
    ///
    /// From `AUCTION_MIN` (32) rows on, an epsilon-scaling auction first finds near-equilibrium
    /// duals (these structured costs make plain column reduction leave most rows free); the
    /// exact Jonker–Volgenant phases then make the solution optimal.
    ///
    /// # Panics
    /// If `cost.len() != n * n`. This is the raw building block: [`crate::lp::exact_ot`] and
    /// the GW solvers validate their inputs and never reach that.
    pub fn solve(&mut self, cost: &[f64], n: usize, start: Start) -> &[usize] {
        let warm = start != Start::Cold;
        assert_eq!(cost.len(), n * n, "assignment cost must be n×n");
        let warm = warm && self.has_duals && self.n == n;
        self.n = n;
        if !warm {
            self.x.clear();
            self.x.resize(n, NONE);
            self.y.clear();
            self.y.resize(n, NONE);
        }
        self.d.resize(n, 0.0);
        self.pred.resize(n, 0);
        self.collist.resize(n, 0);
        if n == 1 {
            self.x[0] = 0;
            self.y[0] = 0;
            self.v.clear();
            self.v.push(cost[0]);
            self.u = vec![0.0];
            self.has_duals = true;
            return &self.x;
        }
        if warm && start == Start::Repriced {
            // Re-price each column so its previous row stays exactly as tight as it was:
            // v_j = c_new[i, j] - u_i for i the row it had. The cost change then only moves
            // rows whose other columns got relatively cheaper.
            for j in 0..n {
                let i = self.y[j];
                if i != NONE {
                    self.v[j] = cost[i * n + j] - self.u[i];
                }
            }
        }
        let mut free: Vec<usize> = if n >= AUCTION_MIN {
            self.auction(cost, n, warm);
            self.keep_tight_rows(cost, n)
        } else if warm {
            self.keep_tight_rows(cost, n)
        } else {
            self.column_reduction(cost, n)
        };
        for _ in 0..2 {
            if free.is_empty() {
                break;
            }
            free = self.augmenting_row_reduction(cost, n, free);
        }
        for f in free {
            self.shortest_augmenting_path(cost, n, f);
        }
        self.u = (0..n)
            .map(|i| cost[i * n + self.x[i]] - self.v[self.x[i]])
            .collect();
        self.has_duals = true;
        &self.x
    }

    /// Forward auction with epsilon scaling (Bertsekas 1988) for near-equilibrium column duals
    /// and an assignment; the exact phases then only repair what epsilon left. Warm starts
    /// keep the previous duals and assignment and start at an epsilon sized by how far the
    /// previous assignment is from the row minima.
    fn auction(&mut self, cost: &[f64], n: usize, warm: bool) {
        let scale = max_abs(cost).max(f64::MIN_POSITIVE);
        // Prices p_j = -v_j: each bid raises the price of the best column to make it
        // eps worse than the bidder's second best.
        if !warm {
            self.v.clear();
            self.v.resize(n, 0.0);
        }
        // Stop coarse: the exact phases settle the last digits more cheaply than more phases.
        let eps_final = scale * 1e-3 / n as f64;
        let mut eps = scale / 8.0;
        let mut keep_first = false;
        if warm {
            // Start at a fraction of the largest gap of a previous pair to its row minimum:
            // a fixed small start made price wars of many tiny bids after big cost changes
            // and wasted phases after small ones. Pairs within the first eps stay assigned.
            let mut max_gap = 0.0f64;
            for i in 0..n {
                let row = &cost[i * n..(i + 1) * n];
                let j = self.x[i];
                let g = row[j] - self.v[j] - reduced_min(row, &self.v);
                self.d[i] = g;
                max_gap = max_gap.max(g);
            }
            eps = (max_gap * 0.05).clamp(eps_final, scale / 8.0);
            keep_first = true;
        }
        let mut queue: Vec<usize> = Vec::with_capacity(n);
        loop {
            queue.clear();
            if keep_first {
                keep_first = false;
                for i in (0..n).rev() {
                    if self.d[i] > eps {
                        let j = self.x[i];
                        self.x[i] = NONE;
                        self.y[j] = NONE;
                        queue.push(i);
                    }
                }
            } else {
                self.x.iter_mut().for_each(|x| *x = NONE);
                self.y.iter_mut().for_each(|y| *y = NONE);
                queue.extend((0..n).rev());
            }
            while let Some(i) = queue.pop() {
                // Two free rows bid from the same prices. The second bid stays valid when it
                // is for another column (a stale runner-up only makes its raise smaller);
                // when both want the same column, the second row bids again later.
                let bids = match queue.pop() {
                    Some(k) => {
                        let [b0, b1] = top2_pair(
                            &cost[i * n..(i + 1) * n],
                            &cost[k * n..(k + 1) * n],
                            &self.v,
                        );
                        if b1.1 == b0.1 {
                            queue.push(k);
                            [(i, b0), (NONE, b1)]
                        } else {
                            [(i, b0), (k, b1)]
                        }
                    }
                    None => [
                        (i, top2(&cost[i * n..(i + 1) * n], &self.v)),
                        (NONE, (0.0, 0, 0.0)),
                    ],
                };
                for (r, (w1, j1, w2)) in bids {
                    if r == NONE {
                        continue;
                    }
                    self.v[j1] -= (w2 - w1) + eps;
                    let owner = self.y[j1];
                    if owner != NONE {
                        self.x[owner] = NONE;
                        queue.push(owner);
                    }
                    self.x[r] = j1;
                    self.y[j1] = r;
                }
            }
            if eps <= eps_final {
                break;
            }
            eps = (eps / 6.0).max(eps_final);
        }
        // From eps-complementary slackness to exact: raise each assigned column's dual by its
        // row's gap to the row minimum. Only rows that were within the gap of another column
        // can lose their minimum; the exact phases repair those.
        for i in 0..n {
            let row = &cost[i * n..(i + 1) * n];
            let j = self.x[i];
            let gap = row[j] - self.v[j] - reduced_min(row, &self.v);
            self.v[j] += gap;
        }
    }

    /// Warm start: keeps each previous pair whose column is still a cheapest one for its row
    /// under the old column duals (the invariant of the later phases) and frees the rest.
    fn keep_tight_rows(&mut self, cost: &[f64], n: usize) -> Vec<usize> {
        let mut free = Vec::new();
        for i in 0..n {
            let row = &cost[i * n..(i + 1) * n];
            let min = reduced_min(row, &self.v);
            let j = self.x[i];
            if row[j] - self.v[j] > min {
                self.x[i] = NONE;
                self.y[j] = NONE;
                free.push(i);
            }
        }
        free
    }

    /// `v_j = min_i c_ij`, each column to its argmin row when that row is still free.
    fn column_reduction(&mut self, cost: &[f64], n: usize) -> Vec<usize> {
        self.v.clear();
        self.v.resize(n, 0.0);
        let mut best = cost[..n].to_vec();
        let mut arg = vec![0usize; n];
        for i in 1..n {
            for (j, &c) in cost[i * n..(i + 1) * n].iter().enumerate() {
                if c < best[j] {
                    best[j] = c;
                    arg[j] = i;
                }
            }
        }
        for j in (0..n).rev() {
            self.v[j] = best[j];
            let i = arg[j];
            if self.x[i] == NONE {
                self.x[i] = j;
                self.y[j] = i;
            }
        }
        (0..n).filter(|&i| self.x[i] == NONE).collect()
    }

    /// One round of JV's augmenting row reduction: each free row takes its cheapest column,
    /// lowering that column's dual to the gap to its second cheapest, and evicts the owner.
    /// Every assigned row keeps a column of minimum reduced cost (the invariant the
    /// shortest-path phase needs). Returns the rows still free.
    fn augmenting_row_reduction(
        &mut self,
        cost: &[f64],
        n: usize,
        mut list: Vec<usize>,
    ) -> Vec<usize> {
        let mut out = Vec::new();
        let end = list.len();
        let mut k = 0;
        // Bounded re-processing: ties resolved by tiny decrements could otherwise run long.
        let mut budget = 8 * n + 64;
        while k < end {
            let i = list[k];
            k += 1;
            let row = &cost[i * n..(i + 1) * n];
            let (u1, mut j1, u2) = top2(row, &self.v);
            let mut i0 = self.y[j1];
            let strict = u1 < u2;
            if strict {
                self.v[j1] -= u2 - u1;
            } else if i0 != NONE {
                // A tie: take another cheapest column instead of evicting.
                let first = j1;
                j1 = (0..n)
                    .find(|&j| j != first && row[j] - self.v[j] == u2)
                    .unwrap_or(first);
                i0 = self.y[j1];
            }
            if i0 != NONE {
                self.x[i0] = NONE;
            }
            self.x[i] = j1;
            self.y[j1] = i;
            if i0 != NONE {
                if strict && budget > 0 {
                    budget -= 1;
                    k -= 1;
                    list[k] = i0;
                } else {
                    out.push(i0);
                }
            }
        }
        out
    }

    /// Augments from free row `f` along a shortest path of reduced costs (Dijkstra with the
    /// columns at the current minimum distance kept as a bucket at the front of `collist`).
    // The bucket loops grow `hi` while scanning `hi..n` from its old value, as JV's
    // `for (k = up; k < dim; k++) ... up++` does: swapped-in entries were already scanned.
    #[allow(clippy::mut_range_bound)]
    fn shortest_augmenting_path(&mut self, cost: &[f64], n: usize, f: usize) {
        let frow = &cost[f * n..(f + 1) * n];
        for (j, (&c, &vj)) in frow.iter().zip(&self.v).enumerate() {
            self.collist[j] = j;
            self.d[j] = c - vj;
            self.pred[j] = f;
        }
        let (mut lo, mut hi, mut last) = (0usize, 0usize, 0usize);
        let mut mind = 0.0;
        let end_of_path;
        'search: loop {
            if lo == hi {
                // Next bucket: all unsettled columns at the new minimum distance.
                last = lo;
                mind = self.d[self.collist[hi]];
                hi += 1;
                for k in hi..n {
                    let j = self.collist[k];
                    let h = self.d[j];
                    if h <= mind {
                        if h < mind {
                            hi = lo;
                            mind = h;
                        }
                        self.collist.swap(k, hi);
                        hi += 1;
                    }
                }
                for k in lo..hi {
                    let j = self.collist[k];
                    if self.y[j] == NONE {
                        end_of_path = j;
                        break 'search;
                    }
                }
            }
            let j1 = self.collist[lo];
            lo += 1;
            let i = self.y[j1];
            let row = &cost[i * n..(i + 1) * n];
            let h = row[j1] - self.v[j1] - mind;
            for k in hi..n {
                let j = self.collist[k];
                let cred = row[j] - self.v[j] - h;
                if cred < self.d[j] {
                    self.pred[j] = i;
                    if cred == mind {
                        if self.y[j] == NONE {
                            end_of_path = j;
                            break 'search;
                        }
                        self.collist.swap(k, hi);
                        hi += 1;
                    }
                    self.d[j] = cred;
                }
            }
        }
        for k in 0..last {
            let j = self.collist[k];
            self.v[j] += self.d[j] - mind;
        }
        let mut j = end_of_path;
        loop {
            let i = self.pred[j];
            self.y[j] = i;
            let prev = self.x[i];
            self.x[i] = j;
            if i == f {
                break;
            }
            j = prev;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(cost: &[f64], n: usize) -> f64 {
        fn rec(cost: &[f64], n: usize, i: usize, used: &mut Vec<bool>) -> f64 {
            if i == n {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..n {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[i * n + j] + rec(cost, n, i + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        rec(cost, n, 0, &mut vec![false; n])
    }

    /// Above the auction threshold, against the network simplex (an independent exact LP), on
    /// random costs, integer costs with ties, and GW-like low-rank-plus-noise costs, cold and
    /// warm across a drifting sequence.
    #[test]
    fn auction_path_matches_network_simplex() {
        let mut state = 99u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let mut solver = Assignment::new();
        let mut simplex = crate::lp::NetworkSimplex::new();
        for n in [33usize, 64, 120] {
            let a: Vec<f64> = (0..n).map(|_| rnd()).collect();
            let b: Vec<f64> = (0..n).map(|_| rnd()).collect();
            let mass = vec![1.0 / n as f64; n];
            for kind in 0..3 {
                for step in 0..4 {
                    let cost: Vec<f64> = (0..n * n)
                        .map(|k| match kind {
                            0 => rnd(),
                            1 => (rnd() * 4.0).floor(),
                            _ => -a[k / n] * b[k % n] - 0.05 * (step as f64) * rnd(),
                        })
                        .collect();
                    let start = [Start::Cold, Start::Duals, Start::Repriced][step % 3];
                    let sigma = solver.solve(&cost, n, start).to_vec();
                    let ours: f64 = (0..n).map(|i| cost[i * n + sigma[i]]).sum::<f64>() / n as f64;
                    simplex.reset();
                    let exact = simplex.solve(&mass, &mass, &cost);
                    assert!(
                        (ours - exact).abs() <= 1e-12 * (1.0 + exact.abs()),
                        "n={n} kind={kind} step={step}: {ours} vs {exact}"
                    );
                    // Duals certify optimality: u_i + v_j <= c_ij everywhere.
                    let (u, v) = (solver.row_duals(), solver.column_duals());
                    for i in 0..n {
                        for j in 0..n {
                            assert!(cost[i * n + j] - u[i] - v[j] >= -1e-9);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn matches_brute_force_and_warm_start() {
        let mut state = 12345u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let mut solver = Assignment::new();
        for n in 1..=7 {
            for round in 0..20 {
                let cost: Vec<f64> = (0..n * n).map(|_| (rnd() * 10.0).floor() - 3.0).collect();
                let start = [Start::Cold, Start::Duals, Start::Repriced][round % 3];
                let sigma = solver.solve(&cost, n, start).to_vec();
                let mut seen = vec![false; n];
                sigma.iter().for_each(|&j| seen[j] = true);
                assert!(seen.iter().all(|&s| s));
                let got: f64 = (0..n).map(|i| cost[i * n + sigma[i]]).sum();
                assert!((got - brute(&cost, n)).abs() < 1e-9, "n={n}");
            }
        }
    }

    /// The AVX-512 kernels agree with the portable lanes, tails and ties included.
    #[test]
    fn simd_kernels_match_portable() {
        let mut state = 5u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        for n in 1..80 {
            for ties in [false, true] {
                let q = |x: f64| if ties { (x * 3.0).floor() } else { x };
                let row: Vec<f64> = (0..n).map(|_| q(rnd())).collect();
                let v: Vec<f64> = (0..n).map(|_| q(rnd()) * 0.5).collect();
                let (w1, j1, w2) = top2(&row, &v);
                let (p1, _, p2) = top2_lanes(&row, &v);
                assert_eq!((w1, w2), (p1, p2), "n={n}");
                assert_eq!(row[j1] - v[j1], w1, "n={n}");
                assert_eq!(reduced_min(&row, &v), reduced_min_lanes(&row, &v), "n={n}");
            }
        }
    }
}
