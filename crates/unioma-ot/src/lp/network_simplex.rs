//! Primal network simplex for the transportation problem `min <C, X>` s.t. `X 1 = a`,
//! `Xᵀ 1 = b`, `X >= 0`, with block-search pricing (as in LEMON/POT) and a strongly feasible
//! spanning tree (Cunningham's leaving-arc rule), which rules out cycling on the very
//! degenerate bases transport problems have.
//!
//! The tree survives between solves with the same marginals, so a new cost starts from the
//! previous optimal basis: only the potentials are recomputed. That is the warm start
//! Frank–Wolfe uses, where the cost changes a little from one iteration to the next.

const NONE: usize = usize::MAX;

/// Reusable solver state: the basis tree, its flows and potentials.
#[derive(Debug, Default, Clone)]
pub struct NetworkSimplex {
    n1: usize,
    n2: usize,
    /// Parent of each node in the basis tree (rows `0..n1`, columns `n1..n1+n2`).
    parent: Vec<usize>,
    depth: Vec<u32>,
    /// Flow on the tree arc joining a node to its parent.
    flow: Vec<f64>,
    children: Vec<Vec<usize>>,
    /// Potentials `u` (rows) then `v` (columns), with `u_i + v_j = c_ij` on tree arcs.
    pot: Vec<f64>,
    root: usize,
    next_arc: usize,
    marginals: (Vec<f64>, Vec<f64>),
    has_basis: bool,
    stack: Vec<usize>,
    path_a: Vec<usize>,
    path_b: Vec<usize>,
    /// Pivots of the last solve.
    pub pivots: usize,
}

impl NetworkSimplex {
    /// A solver with no basis yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Drops the basis, so the next solve starts cold.
    pub fn reset(&mut self) {
        self.has_basis = false;
    }

    /// Whether a basis for these marginals is kept.
    pub fn has_basis_for(&self, a: &[f64], b: &[f64]) -> bool {
        self.has_basis && self.marginals.0 == a && self.marginals.1 == b
    }

    /// Row potentials `u` and column potentials `v` of the last solve.
    pub fn duals(&self) -> (&[f64], &[f64]) {
        (&self.pot[..self.n1], &self.pot[self.n1..])
    }

    /// Sets the basis to the north-west-corner solution along the given visiting orders of
    /// rows and columns. With orders sorted so that the cost is submodular along them (e.g. a
    /// rank-one cost `-x_i y_j` with x, y sorted decreasingly) this basis is already optimal.
    pub fn set_northwest_basis(
        &mut self,
        a: &[f64],
        b: &[f64],
        row_order: &[usize],
        col_order: &[usize],
    ) {
        let (n1, n2) = (a.len(), b.len());
        self.n1 = n1;
        self.n2 = n2;
        let nn = n1 + n2;
        self.parent.clear();
        self.parent.resize(nn, NONE);
        self.depth.clear();
        self.depth.resize(nn, 0);
        self.flow.clear();
        self.flow.resize(nn, 0.0);
        self.children.iter_mut().for_each(Vec::clear);
        self.children.resize_with(nn, Vec::new);
        self.pot.clear();
        self.pot.resize(nn, 0.0);
        self.marginals = (a.to_vec(), b.to_vec());
        self.next_arc = 0;

        let (mut ri, mut cj) = (0usize, 0usize);
        let mut ra = a[row_order[0]];
        let mut rb = b[col_order[0]];
        self.root = row_order[0];
        // The staircase is a path r0 - c0 - ...; each new cell hangs its new node under the
        // node it shares with the previous cell. On a tie the row advances first, so every
        // zero-flow arc points from a row child to its column parent: toward the root, as a
        // strongly feasible tree needs.
        let mut prev_node = self.root;
        let mut new_node = n1 + col_order[0];
        loop {
            let f = ra.min(rb);
            let (i, j) = (row_order[ri], col_order[cj]);
            debug_assert!(new_node == i || new_node == n1 + j);
            self.attach(new_node, prev_node, f);
            ra -= f;
            rb -= f;
            if ri + 1 == n1 && cj + 1 == n2 {
                break;
            }
            let advance_row = if ri + 1 == n1 {
                false
            } else if cj + 1 == n2 {
                true
            } else {
                ra <= rb
            };
            if advance_row {
                ri += 1;
                ra = a[row_order[ri]];
                prev_node = n1 + j;
                new_node = row_order[ri];
            } else {
                cj += 1;
                rb = b[col_order[cj]];
                prev_node = i;
                new_node = n1 + col_order[cj];
            }
        }
        self.has_basis = true;
    }

    fn attach(&mut self, child: usize, parent: usize, flow: f64) {
        self.parent[child] = parent;
        self.depth[child] = self.depth[parent] + 1;
        self.flow[child] = flow;
        self.children[parent].push(child);
    }

    #[inline]
    fn cost_of(&self, cost: &[f64], x: usize, y: usize) -> f64 {
        let (r, c) = if x < self.n1 {
            (x, y - self.n1)
        } else {
            (y, x - self.n1)
        };
        cost[r * self.n2 + c]
    }

    /// Recomputes all potentials from the root for a new cost.
    fn compute_potentials(&mut self, cost: &[f64]) {
        self.pot[self.root] = 0.0;
        self.stack.clear();
        self.stack.push(self.root);
        while let Some(x) = self.stack.pop() {
            for k in 0..self.children[x].len() {
                let c = self.children[x][k];
                self.pot[c] = self.cost_of(cost, x, c) - self.pot[x];
                self.stack.push(c);
            }
        }
    }

    /// Solves for a row-major `n1×n2` cost. Starts from the kept basis when it is for the same
    /// marginals, else from the north-west corner in index order. Returns the optimal cost.
    ///
    /// # Panics
    /// If `cost.len() != a.len() * b.len()`; the marginals must be positive with equal sums
    /// (the raw building block: [`crate::lp::exact_ot`] validates its inputs).
    pub fn solve(&mut self, a: &[f64], b: &[f64], cost: &[f64]) -> f64 {
        let (n1, n2) = (a.len(), b.len());
        assert_eq!(cost.len(), n1 * n2, "cost must be n1×n2");
        if !self.has_basis_for(a, b) {
            let rows: Vec<usize> = (0..n1).collect();
            let cols: Vec<usize> = (0..n2).collect();
            self.set_northwest_basis(a, b, &rows, &cols);
        }
        self.compute_potentials(cost);
        let scale = cost
            .iter()
            .fold(0.0f64, |m, c| m.max(c.abs()))
            .max(f64::MIN_POSITIVE);
        let tol = 1e-13 * scale;
        self.pivots = 0;
        while let Some((i, j)) = self.find_entering(cost, tol) {
            self.pivot(cost, i, n1 + j);
            self.pivots += 1;
        }
        let mut total = 0.0;
        for x in 0..n1 + n2 {
            if self.parent[x] != NONE {
                total += self.flow[x] * self.cost_of(cost, x, self.parent[x]);
            }
        }
        total
    }

    /// Calls `f(row, col, flow)` for every basic cell (flows may be zero).
    pub fn for_each_cell<T>(&self, mut f: impl FnMut(usize, usize, f64) -> T) {
        for x in 0..self.n1 + self.n2 {
            let p = self.parent[x];
            if p == NONE {
                continue;
            }
            let (r, c) = if x < self.n1 {
                (x, p - self.n1)
            } else {
                (p, x - self.n1)
            };
            f(r, c, self.flow[x]);
        }
    }

    /// Block search: the most negative reduced cost in the first block that has one.
    fn find_entering(&mut self, cost: &[f64], tol: f64) -> Option<(usize, usize)> {
        let (n1, n2) = (self.n1, self.n2);
        let total = n1 * n2;
        let block = ((total as f64).sqrt() as usize).clamp(1, total);
        let (u, v) = self.pot.split_at(n1);
        let mut best = -tol;
        let mut best_arc = NONE;
        let mut e = self.next_arc;
        let (mut i, mut j) = (e / n2, e % n2);
        let mut in_block = 0;
        for _ in 0..total {
            let r = cost[e] - u[i] - v[j];
            if r < best {
                best = r;
                best_arc = e;
            }
            e += 1;
            j += 1;
            if j == n2 {
                j = 0;
                i += 1;
                if i == n1 {
                    i = 0;
                    e = 0;
                }
            }
            in_block += 1;
            if in_block == block {
                if best_arc != NONE {
                    break;
                }
                in_block = 0;
            }
        }
        self.next_arc = e;
        (best_arc != NONE).then(|| (best_arc / n2, best_arc % n2))
    }

    /// Pushes flow around the cycle closed by arc `row -> col` and updates the tree.
    fn pivot(&mut self, cost: &[f64], row: usize, col: usize) {
        let n1 = self.n1;
        self.path_a.clear();
        self.path_b.clear();
        let (mut x, mut y) = (row, col);
        while x != y {
            if self.depth[x] >= self.depth[y] {
                self.path_a.push(x);
                x = self.parent[x];
            } else {
                self.path_b.push(y);
                y = self.parent[y];
            }
        }
        // Traverse apex -> row (downwards), row -> col, col -> apex (upwards). Arcs run
        // row -> col; one traversed backwards loses flow. The leaving arc is the last
        // blocking arc met on this traversal (strongly feasible rule).
        let mut theta = f64::INFINITY;
        let mut leave = NONE;
        let mut leave_in_a = false;
        for &c in self.path_a.iter().rev() {
            // Downward from parent to c: backwards iff c is a row.
            if c < n1 && self.flow[c] <= theta {
                theta = self.flow[c];
                leave = c;
                leave_in_a = true;
            }
        }
        for &c in self.path_b.iter() {
            // Upward from c to parent: backwards iff c is a column.
            if c >= n1 && self.flow[c] <= theta {
                theta = self.flow[c];
                leave = c;
                leave_in_a = false;
            }
        }
        debug_assert!(leave != NONE, "a transport cycle always has a blocking arc");
        if theta > 0.0 {
            for &c in &self.path_a {
                if c < n1 {
                    self.flow[c] -= theta;
                } else {
                    self.flow[c] += theta;
                }
            }
            for &c in &self.path_b {
                if c >= n1 {
                    self.flow[c] -= theta;
                } else {
                    self.flow[c] += theta;
                }
            }
        }
        // Re-hang the side that lost its link: the path from its entering endpoint up to the
        // leaving node reverses, and the endpoint hangs under the other endpoint.
        let (path, start, other) = if leave_in_a {
            (std::mem::take(&mut self.path_a), row, col)
        } else {
            (std::mem::take(&mut self.path_b), col, row)
        };
        let t_out = path
            .iter()
            .position(|&c| c == leave)
            .expect("leaving node on its path");
        let old_parent = self.parent[leave];
        remove_child(&mut self.children[old_parent], leave);
        for s in (1..=t_out).rev() {
            self.flow[path[s]] = self.flow[path[s - 1]];
        }
        for s in 0..t_out {
            let (lo, hi) = (path[s], path[s + 1]);
            remove_child(&mut self.children[hi], lo);
            self.children[lo].push(hi);
            self.parent[hi] = lo;
        }
        self.parent[start] = other;
        self.flow[start] = theta;
        self.children[other].push(start);
        if leave_in_a {
            self.path_a = path;
        } else {
            self.path_b = path;
        }
        // Shift potentials of the moved subtree so the entering arc is tight; fix depths.
        let new_pot = self.cost_of(cost, start, other) - self.pot[other];
        let delta = new_pot - self.pot[start];
        let start_is_row = start < n1;
        self.depth[start] = self.depth[other] + 1;
        self.stack.clear();
        self.stack.push(start);
        while let Some(z) = self.stack.pop() {
            if (z < n1) == start_is_row {
                self.pot[z] += delta;
            } else {
                self.pot[z] -= delta;
            }
            let d = self.depth[z] + 1;
            for k in 0..self.children[z].len() {
                let c = self.children[z][k];
                self.depth[c] = d;
                self.stack.push(c);
            }
        }
    }
}

fn remove_child(list: &mut Vec<usize>, c: usize) {
    if let Some(k) = list.iter().position(|&x| x == c) {
        list.swap_remove(k);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(state: &mut u64) -> f64 {
        *state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((*state >> 11) as f64) / ((1u64 << 53) as f64)
    }

    /// Checks primal feasibility and complementary slackness (dual feasibility) of a solve.
    fn check_optimal(ns: &NetworkSimplex, a: &[f64], b: &[f64], cost: &[f64]) {
        let (n1, n2) = (a.len(), b.len());
        let mut rows = vec![0.0; n1];
        let mut cols = vec![0.0; n2];
        ns.for_each_cell(|i, j, f| {
            assert!(f >= 0.0);
            rows[i] += f;
            cols[j] += f;
        });
        for i in 0..n1 {
            assert!((rows[i] - a[i]).abs() < 1e-12);
        }
        for j in 0..n2 {
            assert!((cols[j] - b[j]).abs() < 1e-12);
        }
        let (u, v) = ns.duals();
        for i in 0..n1 {
            for j in 0..n2 {
                assert!(
                    cost[i * n2 + j] - u[i] - v[j] > -1e-9,
                    "dual infeasible at ({i},{j})"
                );
            }
        }
    }

    #[test]
    fn optimal_on_random_and_degenerate_problems() {
        let mut s = 7u64;
        let mut ns = NetworkSimplex::new();
        for (n1, n2) in [(1, 1), (1, 5), (5, 1), (3, 4), (10, 10), (17, 9), (40, 60)] {
            for uniform in [true, false] {
                let mut a: Vec<f64> = (0..n1)
                    .map(|_| if uniform { 1.0 } else { 0.1 + lcg(&mut s) })
                    .collect();
                let mut b: Vec<f64> = (0..n2)
                    .map(|_| if uniform { 1.0 } else { 0.1 + lcg(&mut s) })
                    .collect();
                let sa: f64 = a.iter().sum();
                let sb: f64 = b.iter().sum();
                a.iter_mut().for_each(|x| *x /= sa);
                b.iter_mut().for_each(|x| *x /= sb);
                for round in 0..3 {
                    // Integer costs make ties, the degenerate case.
                    let cost: Vec<f64> =
                        (0..n1 * n2).map(|_| (lcg(&mut s) * 5.0).floor()).collect();
                    if round == 0 {
                        ns.reset();
                    }
                    ns.solve(&a, &b, &cost);
                    check_optimal(&ns, &a, &b, &cost);
                }
            }
        }
    }
}
