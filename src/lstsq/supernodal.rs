//! The per-frame triangular solves of the sparse method: the structure of faer's
//! supernodal Cholesky factor laid out for one right-hand side, with kernels written for it.
//!
//! Why by hand: faer's sparse solve is built for blocks of right-hand sides; with a single
//! one it spends most of its time in per-supernode dispatch (a 2-D grid's factor has
//! thousands of supernodes of one to a few columns). These loops read each factor entry
//! once per pass and nothing else. One frame can use two cores: the elimination tree is
//! cut into two independent groups of subtrees, solved at once, and their common
//! ancestors (`Split`). A stack of frames instead shares each pass over the factor among
//! several frames (`solve_block`).

use crate::core::error::{Result, WfError, try_filled, try_reserve};
use crate::core::par::both;
use crate::core::reconstructor::Value;
use faer::sparse::linalg::cholesky::{SymbolicCholesky, SymbolicCholeskyRaw};
use std::ops::Range;

/// The elimination-tree split is used only if it promises at most this fraction of the
/// one-thread time (in factor entries read).
pub const SPLIT_MAX_TIME_FRACTION: f64 = 0.8;

/// Subtrees opened while searching for a balanced split (a few dozen suffice on grids).
pub const SPLIT_SEARCH_STEPS: usize = 256;

/// The structure of L (L Lᵀ = P M Pᵀ) in supernodal form; the values stay in faer's own
/// array (shared with the dense build's solves, not copied). Supernode s holds `width`
/// consecutive columns from `col`; below its diagonal block it has `rows` rows, listed in
/// `pattern` from `pat`; its values are the (width + rows) x width column-major block at
/// `val`, the diagonal block on top.
pub struct SupernodalFactor {
    n: usize,
    nodes: Vec<Node>,
    pattern: Vec<u32>,
    /// 1 / L[j, j], so that the solves multiply instead of divide.
    inv_diag: Vec<f64>,
    split: Option<Split>,
    /// The largest width + rows: the length of the per-thread scratch.
    max_ld: usize,
}

/// Where supernode s lives: one small record read per visit.
#[derive(Clone, Copy, Debug)]
struct Node {
    val: usize,
    col: u32,
    width: u32,
    pat: u32,
    rows: u32,
}

impl Node {
    fn ld(self) -> usize {
        (self.width + self.rows) as usize
    }
    fn entries(self) -> usize {
        self.ld() * self.width as usize
    }
    fn cols(self) -> Range<usize> {
        self.col as usize..(self.col + self.width) as usize
    }
}

/// Two groups of supernodes whose elimination subtrees are independent (neither updates
/// the other), and their ancestors (`top`). Each is a list of runs of consecutive
/// supernodes, with the matching column ranges.
#[derive(Clone, Debug)]
struct Split {
    runs: [Vec<Range<usize>>; 3],
    cols: [Vec<Range<usize>>; 3],
}

const TOP: usize = 2;

impl SupernodalFactor {
    /// The layout of faer's factor. faer may choose a simplicial factor even when asked for a
    /// supernodal one (it does for a diagonal matrix, where the flop count is 0); then each
    /// column is a supernode of width one (its diagonal first, as faer stores it). An error
    /// when the factor is too large for 32-bit row indices (far beyond any memory limit), or
    /// the system refuses the layout's memory.
    pub fn new(symbolic: &SymbolicCholesky<usize>, values: &[f64]) -> Result<Self> {
        let what = "the per-frame solve's factor layout";
        let too_large = |n: usize| WfError::Numerical(format!("a factor of {n} columns is too large for 32-bit rows"));
        let (n, mut nodes, mut pattern) = (symbolic.nrows(), Vec::new(), Vec::new());
        match symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(sn) => {
                let ns = sn.n_supernodes();
                if n > u32::MAX as usize || sn.row_idx().len() > u32::MAX as usize {
                    return Err(too_large(n));
                }
                let (begin, row_ptr, val) = (sn.supernode_begin(), sn.col_ptr_for_row_idx(), sn.col_ptr_for_val());
                let end = |s: usize| if s + 1 < ns { begin[s + 1] } else { n };
                // faer's pattern of s is row_idx[row_ptr[s]..][..rows] (row_ptr[s + 1] may leave a gap).
                let rows_of = |s: usize| (val[s + 1] - val[s]) / (end(s) - begin[s]) - (end(s) - begin[s]);
                try_reserve(&mut pattern, sn.row_idx().len(), what)?;
                try_reserve(&mut nodes, ns, what)?;
                for s in 0..ns {
                    let pat = pattern.len() as u32;
                    pattern.extend(sn.row_idx()[row_ptr[s]..][..rows_of(s)].iter().map(|&i| i as u32));
                    let (col, width, rows) = (begin[s] as u32, (end(s) - begin[s]) as u32, rows_of(s) as u32);
                    nodes.push(Node { val: val[s], col, width, pat, rows });
                }
            }
            SymbolicCholeskyRaw::Simplicial(sm) => {
                let (col_ptr, row_idx) = (sm.col_ptr(), sm.row_idx());
                if n > u32::MAX as usize || row_idx.len() > u32::MAX as usize {
                    return Err(too_large(n));
                }
                try_reserve(&mut pattern, row_idx.len(), what)?;
                try_reserve(&mut nodes, n, what)?;
                for j in 0..n {
                    let column = &row_idx[col_ptr[j]..col_ptr[j + 1]];
                    if column.first() != Some(&j) {
                        return Err(WfError::Numerical(format!(
                            "simplicial column {j} does not start at its diagonal"
                        )));
                    }
                    let pat = pattern.len() as u32;
                    pattern.extend(column[1..].iter().map(|&i| i as u32));
                    nodes.push(Node { val: col_ptr[j], col: j as u32, width: 1, pat, rows: column.len() as u32 - 1 });
                }
            }
        }
        let mut inv_diag = try_filled(n, 0.0, what)?;
        for node in &nodes {
            for (j, c) in node.cols().enumerate() {
                inv_diag[c] = 1.0 / values[node.val + j * node.ld() + j];
            }
        }
        let max_ld = nodes.iter().map(|nd| nd.ld()).max().unwrap_or(0);
        let mut f = SupernodalFactor { n, nodes, pattern, inv_diag, split: None, max_ld };
        f.split = f.find_split();
        Ok(f)
    }

    fn n_supernodes(&self) -> usize {
        self.nodes.len()
    }

    fn rows(&self, node: Node) -> &[u32] {
        &self.pattern[node.pat as usize..][..node.rows as usize]
    }

    /// Supernode s: (first column, width, rows below the diagonal block, values).
    fn parts<'v, V: Value>(&self, values: &'v [V], s: usize) -> (usize, usize, &[u32], &'v [V]) {
        let node = self.nodes[s];
        (node.col as usize, node.width as usize, self.rows(node), &values[node.val..node.val + node.entries()])
    }

    /// A two-way split of the elimination tree. From the top, subtrees are cut off into
    /// a frontier; the frontier is dealt to two threads largest first, and the largest
    /// subtree is opened up (it joins the sequential ancestors, its children the frontier)
    /// while that lowers the estimated time, max(thread) + ancestors, counted in entries.
    fn find_split(&self) -> Option<Split> {
        let ns = self.n_supernodes();
        let mut col_owner = vec![0usize; self.n];
        for (s, node) in self.nodes.iter().enumerate() {
            col_owner[node.cols()].fill(s);
        }
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); ns];
        let mut frontier = Vec::new();
        let mut cost: Vec<usize> = self.nodes.iter().map(|nd| nd.entries()).collect();
        for s in 0..ns {
            // Parent = the supernode of the first row below the diagonal block (> s).
            match self.rows(self.nodes[s]).iter().min() {
                Some(&i) => {
                    let p = col_owner[i as usize];
                    children[p].push(s);
                    cost[p] += cost[s];
                }
                None => frontier.push(s),
            }
        }
        let total: usize = self.nodes.iter().map(|nd| nd.entries()).sum();
        let mut top_cost = 0;
        let mut best: Option<(usize, Vec<usize>, Vec<u8>)> = None;
        // A few dozen openings find the balance on grids; the bound keeps this cheap.
        for _ in 0..SPLIT_SEARCH_STEPS {
            frontier.sort_unstable_by_key(|&s| std::cmp::Reverse(cost[s]));
            if frontier.len() >= 2 {
                let mut bins = [0usize; 2];
                let side: Vec<u8> = frontier
                    .iter()
                    .map(|&s| {
                        let k = (bins[1] < bins[0]) as usize;
                        bins[k] += cost[s];
                        k as u8
                    })
                    .collect();
                let t = bins[0].max(bins[1]) + top_cost;
                if best.as_ref().is_none_or(|b| t < b.0) {
                    best = Some((t, frontier.clone(), side));
                }
            }
            let Some(&largest) = frontier.first() else { break };
            if children[largest].is_empty() {
                break;
            }
            frontier.swap_remove(0);
            top_cost += self.nodes[largest].entries();
            frontier.extend_from_slice(&children[largest]);
        }
        // Worth two threads only if it cuts the time enough.
        let (t, frontier, side) = best?;
        if t as f64 > SPLIT_MAX_TIME_FRACTION * total as f64 {
            return None;
        }
        let mut group = vec![TOP as u8; ns];
        let mut stack: Vec<(usize, u8)> = frontier.iter().copied().zip(side).collect();
        while let Some((s, k)) = stack.pop() {
            group[s] = k;
            stack.extend(children[s].iter().map(|&c| (c, k)));
        }
        let mut runs: [Vec<Range<usize>>; 3] = Default::default();
        let mut start = 0;
        for s in 1..=ns {
            if s == ns || group[s] != group[start] {
                runs[group[start] as usize].push(start..s);
                start = s;
            }
        }
        let col = |s: usize| self.nodes.get(s).map_or(self.n, |nd| nd.col as usize);
        let cols = runs.clone().map(|r| r.into_iter().map(|r| col(r.start)..col(r.end)).collect());
        Some(Split { runs, cols })
    }

    /// Forward substitution L y = x over the supernodes of `runs`, in place. `g` holds one
    /// supernode's rows contiguously: [its own w columns, then its r pattern rows].
    fn forward<V: Value>(&self, values: &[V], x: &mut [f64], runs: &[Range<usize>], g: &mut [f64]) {
        self.sweep::<V, Forward>(values, x, runs.iter().flat_map(|r| r.clone()), g);
    }

    /// Back substitution Lᵀ z = y over the supernodes of `runs` (visited in reverse), in place.
    fn backward<V: Value>(&self, values: &[V], x: &mut [f64], runs: &[Range<usize>], g: &mut [f64]) {
        self.sweep::<V, Backward>(values, x, runs.iter().rev().flat_map(|r| r.clone().rev()), g);
    }

    /// One pass over `supernodes`: each by the kernel of its width (one to four columns in
    /// registers, wider ones through `g`). Compiled twice, for the baseline x86-64 (SSE2)
    /// and for AVX2 (twice the lanes in the wide kernels), chosen at run time; the same
    /// operations in the same order either way, so the same answer.
    fn sweep<V: Value, P: Pass>(
        &self,
        values: &[V],
        x: &mut [f64],
        supernodes: impl Iterator<Item = usize>,
        g: &mut [f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the one feature this copy was compiled for.
            return unsafe { self.sweep_avx2::<V, P>(values, x, supernodes, g) };
        }
        self.sweep_any::<V, P>(values, x, supernodes, g)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn sweep_avx2<V: Value, P: Pass>(
        &self,
        values: &[V],
        x: &mut [f64],
        supernodes: impl Iterator<Item = usize>,
        g: &mut [f64],
    ) {
        self.sweep_any::<V, P>(values, x, supernodes, g)
    }

    #[inline(always)]
    fn sweep_any<V: Value, P: Pass>(
        &self,
        values: &[V],
        x: &mut [f64],
        supernodes: impl Iterator<Item = usize>,
        g: &mut [f64],
    ) {
        for s in supernodes {
            let (c, w, rows, l) = self.parts(values, s);
            match w {
                1 => P::narrow::<V, 1>(l, rows, &self.inv_diag[c..c + 1], x, c),
                2 => P::narrow::<V, 2>(l, rows, &self.inv_diag[c..c + 2], x, c),
                3 => P::narrow::<V, 3>(l, rows, &self.inv_diag[c..c + 3], x, c),
                4 => P::narrow::<V, 4>(l, rows, &self.inv_diag[c..c + 4], x, c),
                _ => P::wide(self, l, rows, c, w, x, g),
            }
        }
    }

    /// One supernode wider than four columns, through the contiguous scratch `g`.
    #[inline(always)]
    fn forward_wide<V: Value>(&self, l: &[V], rows: &[u32], c: usize, w: usize, x: &mut [f64], g: &mut [f64]) {
        let (xs, tail, g) = wide_parts(x, g, c, w, rows.len());
        let (ld, off) = (w + rows.len(), c + w);
        g[w..].fill(0.0);
        let inv = &self.inv_diag[c..c + w];
        let mut j = 0;
        // Four columns at a time: their 4 x 4 triangle first, then one fused update of
        // the rows below (one load and store of g per four factor entries).
        while j + 4 <= w {
            let cols = [0, 1, 2, 3].map(|k| &l[(j + k) * ld..(j + k + 1) * ld]);
            let v0 = g[j] * inv[j];
            let v1 = (g[j + 1] - cols[0][j + 1].f() * v0) * inv[j + 1];
            let v2 = (g[j + 2] - cols[0][j + 2].f() * v0 - cols[1][j + 2].f() * v1) * inv[j + 2];
            let v3 =
                (g[j + 3] - cols[0][j + 3].f() * v0 - cols[1][j + 3].f() * v1 - cols[2][j + 3].f() * v2) * inv[j + 3];
            g[j..j + 4].copy_from_slice(&[v0, v1, v2, v3]);
            let below = j + 4;
            for ((((gt, &a0), &a1), &a2), &a3) in g[below..]
                .iter_mut()
                .zip(&cols[0][below..])
                .zip(&cols[1][below..])
                .zip(&cols[2][below..])
                .zip(&cols[3][below..])
            {
                *gt -= (a0.f() * v0 + a1.f() * v1) + (a2.f() * v2 + a3.f() * v3);
            }
            j += 4;
        }
        while j < w {
            let col = &l[j * ld..(j + 1) * ld];
            let v = g[j] * inv[j];
            g[j] = v;
            for (gt, &a) in g[j + 1..].iter_mut().zip(&col[j + 1..]) {
                *gt -= a.f() * v;
            }
            j += 1;
        }
        xs.copy_from_slice(&g[..w]);
        for (&i, &t) in rows.iter().zip(&g[w..]) {
            tail[i as usize - off] += t;
        }
    }

    /// One supernode wider than four columns, through the contiguous scratch `g`.
    #[inline(always)]
    fn backward_wide<V: Value>(&self, l: &[V], rows: &[u32], c: usize, w: usize, x: &mut [f64], g: &mut [f64]) {
        let (xs, tail, g) = wide_parts(x, g, c, w, rows.len());
        let (ld, off) = (w + rows.len(), c + w);
        for (gt, &i) in g[w..].iter_mut().zip(rows) {
            *gt = tail[i as usize - off];
        }
        let inv = &self.inv_diag[c..c + w];
        let mut j = w;
        // Four columns at a time: their dot products with the already solved rows
        // below share the loads of g, then the 4 x 4 triangle.
        while j >= 4 {
            j -= 4;
            let cols = [0, 1, 2, 3].map(|k| &l[(j + k) * ld..(j + k + 1) * ld]);
            let below = j + 4;
            let [d0, d1, d2, d3] = dot4(cols.map(|col| &col[below..]), &g[below..]);
            let v3 = (g[j + 3] - d3) * inv[j + 3];
            let v2 = (g[j + 2] - d2 - cols[2][j + 3].f() * v3) * inv[j + 2];
            let v1 = (g[j + 1] - d1 - cols[1][j + 2].f() * v2 - cols[1][j + 3].f() * v3) * inv[j + 1];
            let v0 = (g[j] - d0 - cols[0][j + 1].f() * v1 - cols[0][j + 2].f() * v2 - cols[0][j + 3].f() * v3) * inv[j];
            g[j..j + 4].copy_from_slice(&[v0, v1, v2, v3]);
        }
        while j > 0 {
            j -= 1;
            let col = &l[j * ld..(j + 1) * ld];
            g[j] = (g[j] - dot(&col[j + 1..], &g[j + 1..])) * inv[j];
        }
        xs.copy_from_slice(&g[..w]);
    }

    /// x := (L Lᵀ)⁻¹ b, x in factor order, `values` the factor's; `rhs(rows, dst)` writes
    /// b[rows] into dst (so that each thread of a split solve assembles its own part).
    /// `spare` (length n) is the second thread's copy of x when the solve is split; `rows`
    /// the two threads' scratch (resized here once: the loops never change a length,
    /// because the two Vec headers share a cache line, and writing it from both threads
    /// made the split solve no faster than one thread).
    pub fn solve<V: Value>(
        &self,
        values: &[V],
        rhs: impl Fn(std::ops::Range<usize>, &mut [f64]) + Sync,
        x: &mut [f64],
        spare: &mut [f64],
        rows: &mut [Vec<f64>; 2],
        parallel: bool,
    ) {
        let (n, ns) = (self.n, self.n_supernodes());
        for r in rows.iter_mut() {
            r.resize(self.max_ld, 0.0);
        }
        let [t0, t1] = rows.each_mut().map(|r| &mut r[..]);
        match &self.split {
            Some(Split { runs, cols }) if parallel => {
                // The second group works on `spare`: its own columns plus a private copy
                // of the ancestors' columns, which receive both groups' updates.
                both(
                    || {
                        for c in cols[0].iter().chain(&cols[TOP]) {
                            rhs(c.clone(), &mut x[c.clone()]);
                        }
                        self.forward(values, x, &runs[0], t0)
                    },
                    || {
                        for c in &cols[1] {
                            rhs(c.clone(), &mut spare[c.clone()]);
                        }
                        for c in &cols[TOP] {
                            spare[c.clone()].fill(0.0);
                        }
                        self.forward(values, spare, &runs[1], t1)
                    },
                );
                for c in &cols[TOP] {
                    for (xi, si) in x[c.clone()].iter_mut().zip(&spare[c.clone()]) {
                        *xi += si;
                    }
                }
                self.forward(values, x, &runs[TOP], t0);
                self.backward(values, x, &runs[TOP], t0);
                for c in &cols[TOP] {
                    spare[c.clone()].copy_from_slice(&x[c.clone()]);
                }
                both(|| self.backward(values, x, &runs[0], t0), || self.backward(values, spare, &runs[1], t1));
                for c in &cols[1] {
                    x[c.clone()].copy_from_slice(&spare[c.clone()]);
                }
            }
            _ => {
                // One run of every supernode (the same form as a split's runs).
                #[allow(clippy::single_range_in_vec_init)]
                let all = [0..ns];
                rhs(0..n, x);
                self.forward(values, x, &all, t0);
                self.backward(values, x, &all, t0);
            }
        }
    }

    /// x := (L Lᵀ)⁻¹ x for K right-hand sides at once, interleaved (x[i * K + q] is row i
    /// of right-hand side q): each factor entry is read once for all K, so a stack costs
    /// less per frame than single frames when reading the factor is the bottleneck.
    /// Sequential; `g` is scratch.
    pub fn solve_block<V: Value, const K: usize>(&self, values: &[V], x: &mut [f64], g: &mut Vec<f64>) {
        g.resize(self.max_ld * K, 0.0);
        for node in &self.nodes {
            let (c, w, ld) = (node.col as usize, node.width as usize, node.ld());
            let (l, rows, g) = (&values[node.val..node.val + node.entries()], self.rows(*node), &mut g[..ld * K]);
            g[..w * K].copy_from_slice(&x[c * K..(c + w) * K]);
            g[w * K..].fill(0.0);
            for j in 0..w {
                let col = &l[j * ld..(j + 1) * ld];
                let (done, rest) = g.split_at_mut((j + 1) * K);
                let v: [f64; K] = std::array::from_fn(|q| done[j * K + q] * self.inv_diag[c + j]);
                done[j * K..].copy_from_slice(&v);
                for (gt, &a) in rest.chunks_exact_mut(K).zip(&col[j + 1..]) {
                    for q in 0..K {
                        gt[q] -= a.f() * v[q];
                    }
                }
            }
            x[c * K..(c + w) * K].copy_from_slice(&g[..w * K]);
            for (&i, gt) in rows.iter().zip(g[w * K..].chunks_exact(K)) {
                for q in 0..K {
                    x[i as usize * K + q] += gt[q];
                }
            }
        }
        for node in self.nodes.iter().rev() {
            let (c, w, ld) = (node.col as usize, node.width as usize, node.ld());
            let (l, rows, g) = (&values[node.val..node.val + node.entries()], self.rows(*node), &mut g[..ld * K]);
            g[..w * K].copy_from_slice(&x[c * K..(c + w) * K]);
            for (&i, gt) in rows.iter().zip(g[w * K..].chunks_exact_mut(K)) {
                gt.copy_from_slice(&x[i as usize * K..][..K]);
            }
            for j in (0..w).rev() {
                let col = &l[j * ld..(j + 1) * ld];
                let (head, solved) = g.split_at_mut((j + 1) * K);
                let mut acc = [0.0; K];
                for (gt, &a) in solved.chunks_exact(K).zip(&col[j + 1..]) {
                    for q in 0..K {
                        acc[q] += a.f() * gt[q];
                    }
                }
                for q in 0..K {
                    head[j * K + q] = (head[j * K + q] - acc[q]) * self.inv_diag[c + j];
                }
            }
            x[c * K..(c + w) * K].copy_from_slice(&g[..w * K]);
        }
    }

    /// The work (entries) of the two threads and of the sequential ancestors, for tests
    /// and tuning; None if the solve does not split.
    pub fn split_work(&self) -> Option<[usize; 3]> {
        let work =
            |runs: &Vec<Range<usize>>| runs.iter().flat_map(|r| r.clone()).map(|s| self.nodes[s].entries()).sum();
        self.split.as_ref().map(|sp| [work(&sp.runs[0]), work(&sp.runs[1]), work(&sp.runs[TOP])])
    }
}
/// A wide supernode's working set: its own w entries of x, the entries after them (its
/// pattern rows, offset by c + w) and the scratch g cut to w + rows, its head loaded.
#[inline(always)]
fn wide_parts<'a>(
    x: &'a mut [f64],
    g: &'a mut [f64],
    c: usize,
    w: usize,
    rows: usize,
) -> (&'a mut [f64], &'a mut [f64], &'a mut [f64]) {
    let (head, tail) = x.split_at_mut(c + w);
    let (xs, g) = (&mut head[c..], &mut g[..w + rows]);
    g[..w].copy_from_slice(xs);
    (xs, tail, g)
}

/// The two substitutions, each a kernel per narrow width and one for wide supernodes.
trait Pass {
    fn narrow<V: Value, const W: usize>(l: &[V], rows: &[u32], inv: &[f64], x: &mut [f64], c: usize);
    #[allow(clippy::too_many_arguments)]
    fn wide<V: Value>(f: &SupernodalFactor, l: &[V], rows: &[u32], c: usize, w: usize, x: &mut [f64], g: &mut [f64]);
}

/// A pass made of a narrow kernel and a wide one.
macro_rules! pass {
    ($name:ident, $narrow:ident, $wide:ident) => {
        struct $name;
        impl Pass for $name {
            #[inline(always)]
            fn narrow<V: Value, const W: usize>(l: &[V], rows: &[u32], inv: &[f64], x: &mut [f64], c: usize) {
                $narrow::<V, W>(l, rows, inv, x, c)
            }
            #[inline(always)]
            fn wide<V: Value>(
                f: &SupernodalFactor,
                l: &[V],
                rows: &[u32],
                c: usize,
                w: usize,
                x: &mut [f64],
                g: &mut [f64],
            ) {
                f.$wide(l, rows, c, w, x, g)
            }
        }
    };
}

pass!(Forward, forward_narrow, forward_wide);
pass!(Backward, backward_narrow, backward_wide);

/// Forward substitution for a supernode of W columns starting at column c: solve its
/// W x W triangle in registers, then subtract its rows' updates straight from x.
#[inline(always)]
fn forward_narrow<V: Value, const W: usize>(l: &[V], rows: &[u32], inv: &[f64], x: &mut [f64], c: usize) {
    let r = rows.len();
    let ld = W + r;
    let mut v = [0.0; W];
    for j in 0..W {
        let mut t = x[c + j];
        for k in 0..j {
            t -= l[k * ld + j].f() * v[k];
        }
        v[j] = t * inv[j];
    }
    x[c..c + W].copy_from_slice(&v);
    if W == 1 {
        for (&i, &a) in rows.iter().zip(&l[1..]) {
            x[i as usize] -= a.f() * v[0];
        }
        return;
    }
    let cols: [&[V]; W] = std::array::from_fn(|k| &l[k * ld + W..][..r]);
    for t in 0..r {
        let mut acc = 0.0;
        for k in 0..W {
            acc += cols[k][t].f() * v[k];
        }
        x[rows[t] as usize] -= acc;
    }
}

/// Back substitution for a supernode of W columns: gather its rows' dot products, then
/// solve the transposed W x W triangle.
#[inline(always)]
fn backward_narrow<V: Value, const W: usize>(l: &[V], rows: &[u32], inv: &[f64], x: &mut [f64], c: usize) {
    let r = rows.len();
    let ld = W + r;
    let mut acc = [0.0; W];
    if W == 1 {
        for (&i, &a) in rows.iter().zip(&l[1..]) {
            acc[0] += a.f() * x[i as usize];
        }
    } else {
        let cols: [&[V]; W] = std::array::from_fn(|k| &l[k * ld + W..][..r]);
        for t in 0..r {
            let xi = x[rows[t] as usize];
            for k in 0..W {
                acc[k] += cols[k][t].f() * xi;
            }
        }
    }
    let mut v = [0.0; W];
    for j in (0..W).rev() {
        let mut t = x[c + j] - acc[j];
        for k in j + 1..W {
            t -= l[j * ld + k].f() * v[k];
        }
        v[j] = t * inv[j];
    }
    x[c..c + W].copy_from_slice(&v);
}

/// Four dot products against one shared vector, four rows at a time (one vector register
/// of partial sums per column under AVX2).
#[inline(always)]
fn dot4<V: Value>(cols: [&[V]; 4], g: &[f64]) -> [f64; 4] {
    let mut acc = [[0.0; 4]; 4];
    let len = g.len();
    let quads = len / 4;
    for q in 0..quads {
        let gq: [f64; 4] = g[4 * q..4 * q + 4].try_into().expect("four");
        for k in 0..4 {
            let c = &cols[k][4 * q..4 * q + 4];
            for lane in 0..4 {
                acc[k][lane] += c[lane].f() * gq[lane];
            }
        }
    }
    let mut out = acc.map(|a| (a[0] + a[1]) + (a[2] + a[3]));
    for t in 4 * quads..len {
        for k in 0..4 {
            out[k] += cols[k][t].f() * g[t];
        }
    }
    out
}

/// A dot product with four accumulators (a single one serializes on the add latency).
#[inline(always)]
fn dot<V: Value>(a: &[V], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k].f() * y[k];
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(x, y)| x.f() * y).sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::testing::lcg;
    use faer::Par;
    use faer::Side;
    use faer::dyn_stack::{MemBuffer, MemStack};
    use faer::sparse::linalg::SupernodalThreshold;
    use faer::sparse::linalg::SymbolicSupernodalParams;
    use faer::sparse::linalg::cholesky::{CholeskySymbolicParams, SymmetricOrdering, factorize_symbolic_cholesky};
    use faer::sparse::{SparseColMat, Triplet};

    /// An SPD matrix of cliques of `sizes` (each its own subtree), every clique joined to
    /// a separator clique of 3: fundamental supernodes of each width, and an elimination
    /// tree that splits in two. Dense, row-major, with its faer factorization.
    fn cliques(sizes: &[usize]) -> (usize, Vec<f64>, SymbolicCholesky<usize>, Vec<f64>) {
        cliques_with(sizes, SupernodalThreshold::FORCE_SUPERNODAL)
    }

    fn cliques_with(
        sizes: &[usize],
        threshold: SupernodalThreshold,
    ) -> (usize, Vec<f64>, SymbolicCholesky<usize>, Vec<f64>) {
        let sep = 3;
        let n = sizes.iter().sum::<usize>() + sep;
        let mut dense = vec![0.0; n * n];
        let r = lcg(11, n * n);
        let mut couple = |i: usize, j: usize, k: usize| {
            let v = 0.1 + 0.05 * r[k % r.len()];
            dense[i * n + j] += v;
            dense[j * n + i] += v;
        };
        let mut start = 0;
        let separator: Vec<usize> = (n - sep..n).collect();
        for &s in sizes {
            let members: Vec<usize> = (start..start + s).chain(separator.iter().copied()).collect();
            for (a, &i) in members.iter().enumerate() {
                for &j in &members[a + 1..] {
                    couple(i, j, i * 7 + j);
                }
            }
            start += s;
        }
        for i in 0..n {
            dense[i * n + i] = n as f64; // diagonally dominant: SPD
        }
        let triplets: Vec<Triplet<usize, usize, f64>> = (0..n)
            .flat_map(|j| (j..n).map(move |i| (i, j)))
            .filter(|&(i, j)| dense[i * n + j] != 0.0)
            .map(|(i, j)| Triplet::new(i, j, dense[i * n + j]))
            .collect();
        let m = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets).unwrap();
        let symbolic = factorize_symbolic_cholesky(
            m.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: threshold,
                supernodal_params: SymbolicSupernodalParams { relax: None },
                ..Default::default()
            },
        )
        .unwrap();
        let mut values = vec![0.0; symbolic.len_val()];
        let mut mem = MemBuffer::new(symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()));
        symbolic
            .factorize_numeric_llt(
                &mut values,
                m.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .unwrap();
        (n, dense, symbolic, values)
    }

    /// x = M⁻¹ b by a dense Cholesky (the reference), M row-major.
    fn dense_solve(n: usize, m: &[f64], b: &[f64]) -> Vec<f64> {
        let mut l = vec![0.0; n * n];
        for j in 0..n {
            let d = m[j * n + j] - (0..j).map(|k| l[j * n + k] * l[j * n + k]).sum::<f64>();
            l[j * n + j] = d.sqrt();
            for i in j + 1..n {
                l[i * n + j] = (m[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>()) / l[j * n + j];
            }
        }
        let mut y = b.to_vec();
        for i in 0..n {
            y[i] = (y[i] - (0..i).map(|k| l[i * n + k] * y[k]).sum::<f64>()) / l[i * n + i];
        }
        for i in (0..n).rev() {
            y[i] = (y[i] - (i + 1..n).map(|k| l[k * n + i] * y[k]).sum::<f64>()) / l[i * n + i];
        }
        y
    }

    #[test]
    fn every_kernel_and_the_split_solve_match_a_dense_solve() {
        let (n, dense, symbolic, values) = cliques(&[1, 2, 3, 4, 5, 6, 8, 1, 2, 3, 4, 7]);
        let factor = SupernodalFactor::new(&symbolic, &values).expect("supernodal");
        let widths: Vec<u32> = factor.nodes.iter().map(|nd| nd.width).collect();
        for w in 1..=5 {
            assert!(widths.iter().any(|&x| x == w || (w == 5 && x > 4)), "no supernode of width {w}: {widths:?}");
        }
        check_solves(n, &dense, &symbolic, &values, &factor);
    }

    #[test]
    fn a_simplicial_factor_is_laid_out_as_width_one_supernodes() {
        // What faer returns for a diagonal matrix whatever it is asked; forced here on a
        // matrix with fill, so that the width-one layout meets real rows below the diagonal.
        let (n, dense, symbolic, values) = cliques_with(&[1, 2, 3, 4, 5], SupernodalThreshold::FORCE_SIMPLICIAL);
        assert!(matches!(symbolic.raw(), SymbolicCholeskyRaw::Simplicial(_)));
        let factor = SupernodalFactor::new(&symbolic, &values).expect("width-one layout");
        assert!(factor.nodes.iter().all(|nd| nd.width == 1));
        check_solves(n, &dense, &symbolic, &values, &factor);
    }

    /// The one-thread, split and block solves of `factor` against a dense solve.
    fn check_solves(
        n: usize,
        dense: &[f64],
        symbolic: &SymbolicCholesky<usize>,
        values: &[f64],
        factor: &SupernodalFactor,
    ) {
        // In factor order: M_perm[i][j] = M[fwd[i]][fwd[j]].
        let fwd = symbolic.perm().map(|p| p.arrays().0.to_vec()).unwrap_or_else(|| (0..n).collect());
        let permuted: Vec<f64> = (0..n * n).map(|k| dense[fwd[k / n] * n + fwd[k % n]]).collect();
        let b = lcg(3, n);
        let want = dense_solve(n, &permuted, &b);
        let close = |x: &[f64], what: &str| {
            let err = x.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-13, "{what}: max error {err:.2e}");
        };
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(|| {
            assert!(factor.split_work().is_some(), "the cliques' tree should split in two");
            for parallel in [false, true] {
                let (mut x, mut spare, mut rows) = (vec![0.0; n], vec![0.0; n], [Vec::new(), Vec::new()]);
                factor.solve(values, |r, dst| dst.copy_from_slice(&b[r]), &mut x, &mut spare, &mut rows, parallel);
                close(&x, if parallel { "split solve" } else { "one thread" });
            }
        });
        // Blocks of right-hand sides: K copies scaled 1..=K, interleaved.
        fn block<const K: usize>(factor: &SupernodalFactor, values: &[f64], b: &[f64]) -> Vec<Vec<f64>> {
            let n = b.len();
            let mut x: Vec<f64> = (0..n * K).map(|k| b[k / K] * (k % K + 1) as f64).collect();
            factor.solve_block::<_, K>(values, &mut x, &mut Vec::new());
            (0..K).map(|q| (0..n).map(|i| x[i * K + q] / (q + 1) as f64).collect()).collect()
        }
        for x in block::<4>(factor, values, &b).iter().chain(&block::<8>(factor, values, &b)) {
            close(x, "block");
        }
        // The float32 copy of the factor through the same kernels: float32 rounding of L
        // (these matrices are well conditioned), not float64, not worse.
        let single: Vec<f32> = values.iter().map(|&v| v as f32).collect();
        let (mut x, mut spare, mut rows) = (vec![0.0; n], vec![0.0; n], [Vec::new(), Vec::new()]);
        factor.solve(&single, |r, dst| dst.copy_from_slice(&b[r]), &mut x, &mut spare, &mut rows, false);
        let mut blocked: Vec<f64> = (0..n * 4).map(|k| b[k / 4]).collect();
        factor.solve_block::<_, 4>(&single, &mut blocked, &mut Vec::new());
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        for (what, got) in [("one frame", x), ("block", (0..n).map(|i| blocked[i * 4 + 3]).collect())] {
            let err = got.iter().zip(&want).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max) / scale;
            assert!(1e-12 < err && err < 1e-6, "float32 factor, {what}: max error {err:.2e}");
        }
    }

    #[test]
    fn the_split_balances_the_two_threads() {
        let (_, _, symbolic, values) = cliques(&[6, 6, 6, 6, 5, 5, 5, 5]);
        let factor = SupernodalFactor::new(&symbolic, &values).unwrap();
        let [a, b, top] = factor.split_work().expect("a split");
        let total = a + b + top;
        assert!(a.max(b) + top <= (SPLIT_MAX_TIME_FRACTION * total as f64) as usize, "{a} {b} {top}");
        assert!(a.min(b) * 3 >= a.max(b) * 2, "unbalanced: {a} vs {b}");
    }
}
