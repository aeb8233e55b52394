//! The null space of A (the modes no slope sees) as disjoint groups of phase points: the
//! null space is spanned by the groups' indicator vectors. `NullSpace` labels each valid
//! phase point with its group, so that the unseen modes come off a phase in two passes
//! (group means, then subtraction): the minimum-norm representative, as pinv(A) gives.

/// Null-space groups as labels, for removing the unseen modes from a phase in two passes.
#[derive(Clone, Debug)]
pub struct NullSpace {
    label: Vec<u32>,
    inv_count: Vec<f64>,
}

impl NullSpace {
    /// Labels for `n` points from disjoint groups that cover them.
    pub fn from_groups(groups: &[Vec<usize>], n: usize) -> NullSpace {
        let mut label = vec![0u32; n];
        let mut inv_count = Vec::with_capacity(groups.len());
        for (g, group) in groups.iter().enumerate() {
            for &i in group {
                label[i] = g as u32;
            }
            inv_count.push(1.0 / group.len() as f64);
        }
        NullSpace { label, inv_count }
    }

    pub fn groups(&self) -> usize {
        self.inv_count.len()
    }

    /// The group of point `i`.
    pub fn label(&self, i: usize) -> usize {
        self.label[i] as usize
    }

    /// 1 / the size of group `g` (its mean's weight).
    pub fn weight(&self, g: usize) -> f64 {
        self.inv_count[g]
    }

    /// Means of `value(i)` over each group, into `means` (resized to the group count).
    pub fn means(&self, value: impl Fn(usize) -> f64, means: &mut Vec<f64>) {
        means.clear();
        means.resize(self.inv_count.len(), 0.0);
        if self.inv_count.is_empty() {
            return; // nothing unseen (a prior fixes every mode)
        }
        if self.inv_count.len() <= 2 {
            // Piston, or piston and waffle: sums in registers (not a loop-carried store),
            // four partial sums each so that the adds do not wait on one another.
            let (mut a, mut b) = ([0.0f64; 4], [0.0f64; 4]);
            let chunks = self.label.len() / 4;
            for c in 0..chunks {
                for k in 0..4 {
                    let i = 4 * c + k;
                    let v = value(i);
                    let in_second = if self.label[i] == 0 { 0.0 } else { 1.0 };
                    b[k] += v * in_second;
                    a[k] += v - v * in_second;
                }
            }
            for i in 4 * chunks..self.label.len() {
                let v = value(i);
                if self.label[i] == 0 { a[0] += v } else { b[0] += v }
            }
            means[0] = a.iter().sum();
            if let Some(m) = means.get_mut(1) {
                *m = b.iter().sum();
            }
        } else {
            for (i, &l) in self.label.iter().enumerate() {
                means[l as usize] += value(i);
            }
        }
        for (m, w) in means.iter_mut().zip(&self.inv_count) {
            *m *= w;
        }
    }

    /// The same groups over a subset of the points, reordered: entry k is point
    /// `points[k]` (the group sizes, and so the means' weights, stay those of all points).
    pub fn permuted(&self, points: &[usize]) -> NullSpace {
        NullSpace { label: points.iter().map(|&p| self.label[p]).collect(), inv_count: self.inv_count.clone() }
    }

    /// Group mean to subtract from valid phase point `i`.
    #[inline]
    pub fn mean_of(&self, means: &[f64], i: usize) -> f64 {
        means.get(self.label[i] as usize).copied().unwrap_or(0.0)
    }

    /// Projects `phase` (valid points) onto the complement of the null space: the
    /// minimum-norm representative.
    pub fn remove(&self, phase: &mut [f64], means: &mut Vec<f64>) {
        self.means(|i| phase[i], means);
        for (i, v) in phase.iter_mut().enumerate() {
            *v -= self.mean_of(means, i);
        }
    }
}

pub(crate) struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    pub(crate) fn new(n: usize) -> Self {
        UnionFind { parent: (0..n).collect() }
    }
    pub(crate) fn find(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }
    /// The sets, each listed in increasing order, in the order of their first member.
    pub(crate) fn groups(&mut self) -> Vec<Vec<usize>> {
        let n = self.parent.len();
        let mut root_group = vec![usize::MAX; n];
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for i in 0..n {
            let r = self.find(i);
            if root_group[r] == usize::MAX {
                root_group[r] = groups.len();
                groups.push(Vec::new());
            }
            groups[root_group[r]].push(i);
        }
        groups
    }

    pub(crate) fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra.max(rb)] = ra.min(rb);
        }
    }
}
