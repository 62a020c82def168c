//! Dense linear assignment by shortest augmenting paths (Hungarian method in the
//! Jonker–Volgenant form), warm-startable from the column duals of a previous solve.
//!
//! Used as the LP of Frank–Wolfe when both sides have `n` points of mass `1/n`: the optimal
//! vertex of the transport polytope is then a permutation.

const NONE: usize = usize::MAX;

/// Reusable solver state: duals and scratch for one size.
#[derive(Debug, Default, Clone)]
pub struct Assignment {
    n: usize,
    u: Vec<f64>,
    v: Vec<f64>,
    /// `row_of_col[j]`, with a dummy column at index `n`.
    row_of_col: Vec<usize>,
    col_of_row: Vec<usize>,
    minv: Vec<f64>,
    way: Vec<usize>,
    used: Vec<bool>,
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

    /// Minimises `sum_i cost[i, sigma(i)]` over permutations of a row-major `n×n` cost.
    /// With `warm`, starts from the column duals of the previous solve of the same size.
    /// Returns `sigma` (row -> column).
    pub fn solve(&mut self, cost: &[f64], n: usize, warm: bool) -> &[usize] {
        assert_eq!(cost.len(), n * n, "assignment cost must be n×n");
        let warm = warm && self.has_duals && self.n == n;
        if !warm {
            self.n = n;
            self.v.clear();
            self.v.resize(n + 1, 0.0);
        }
        self.u.clear();
        self.u.resize(n, 0.0);
        self.row_of_col.clear();
        self.row_of_col.resize(n + 1, NONE);
        self.col_of_row.clear();
        self.col_of_row.resize(n, NONE);
        self.minv.resize(n + 1, 0.0);
        self.way.resize(n + 1, 0);
        self.used.resize(n + 1, false);

        // Feasible duals: u_i = min_j (c_ij - v_j), then raise v_j = min_i (c_ij - u_i).
        // Their argmins are tight edges; take those that do not collide as the start matching.
        let mut row_arg = vec![0usize; n];
        for i in 0..n {
            let row = &cost[i * n..(i + 1) * n];
            let (mut best, mut arg) = (f64::INFINITY, 0);
            for (j, (&c, &vj)) in row.iter().zip(&self.v[..n]).enumerate() {
                let r = c - vj;
                if r < best {
                    best = r;
                    arg = j;
                }
            }
            self.u[i] = best;
            row_arg[i] = arg;
        }
        for i in 0..n {
            let j = row_arg[i];
            if self.row_of_col[j] == NONE {
                self.row_of_col[j] = i;
                self.col_of_row[i] = j;
            }
        }
        // Column pass only raises v for columns still free (matched ones stay tight).
        for j in 0..n {
            if self.row_of_col[j] != NONE {
                continue;
            }
            let (mut best, mut arg) = (f64::INFINITY, 0);
            for i in 0..n {
                let r = cost[i * n + j] - self.u[i];
                if r < best {
                    best = r;
                    arg = i;
                }
            }
            self.v[j] = best;
            if self.col_of_row[arg] == NONE {
                self.row_of_col[j] = arg;
                self.col_of_row[arg] = j;
            }
        }
        for i in 0..n {
            if self.col_of_row[i] == NONE {
                self.augment(cost, n, i);
            }
        }
        for j in 0..n {
            self.col_of_row[self.row_of_col[j]] = j;
        }
        self.has_duals = true;
        &self.col_of_row
    }

    /// Adds free row `i` by a Dijkstra search over reduced costs from the dummy column.
    fn augment(&mut self, cost: &[f64], n: usize, i: usize) {
        let dummy = n;
        self.minv.iter_mut().for_each(|m| *m = f64::INFINITY);
        self.used.iter_mut().for_each(|u| *u = false);
        self.row_of_col[dummy] = i;
        let mut j0 = dummy;
        loop {
            self.used[j0] = true;
            let i0 = self.row_of_col[j0];
            let ui0 = self.u[i0];
            let row = &cost[i0 * n..(i0 + 1) * n];
            let mut delta = f64::INFINITY;
            let mut j1 = dummy;
            for j in 0..n {
                if self.used[j] {
                    continue;
                }
                let cur = row[j] - ui0 - self.v[j];
                if cur < self.minv[j] {
                    self.minv[j] = cur;
                    self.way[j] = j0;
                }
                if self.minv[j] < delta {
                    delta = self.minv[j];
                    j1 = j;
                }
            }
            if j1 == dummy {
                // Only reachable with non-finite costs, which callers exclude.
                break;
            }
            for j in 0..=n {
                if self.used[j] {
                    let r = self.row_of_col[j];
                    self.u[r] += delta;
                    self.v[j] -= delta;
                } else {
                    self.minv[j] -= delta;
                }
            }
            j0 = j1;
            if self.row_of_col[j0] == NONE {
                break;
            }
        }
        loop {
            let j1 = self.way[j0];
            self.row_of_col[j0] = self.row_of_col[j1];
            j0 = j1;
            if j0 == dummy {
                break;
            }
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

    #[test]
    fn matches_brute_force_and_warm_start() {
        let mut state = 12345u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((state >> 11) as f64) / ((1u64 << 53) as f64)
        };
        let mut solver = Assignment::new();
        for n in 1..=7 {
            for round in 0..20 {
                let cost: Vec<f64> = (0..n * n).map(|_| (rnd() * 10.0).floor() - 3.0).collect();
                let sigma = solver.solve(&cost, n, round % 2 == 1).to_vec();
                let mut seen = vec![false; n];
                sigma.iter().for_each(|&j| seen[j] = true);
                assert!(seen.iter().all(|&s| s));
                let got: f64 = (0..n).map(|i| cost[i * n + sigma[i]]).sum();
                assert!((got - brute(&cost, n)).abs() < 1e-9, "n={n}");
            }
        }
    }
}
