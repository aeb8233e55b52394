//! The chains of one domain (steps 1-2 of the module notes): the points joined by known
//! differences along each row (horizontal pass) and column (vertical pass), integrated by
//! cumulative sums, each chain's constant from its placed neighbours; the two passes
//! averaged piece by piece.

use crate::geometry::null_space::UnionFind;

/// A chain: `len` points from local point `start`, `step` apart, joined by the
/// differences `edges[edge0 ..]` (global difference indices); its constant from `links`.
pub(super) struct Chain {
    pub(super) start: u32,
    pub(super) step: u32,
    pub(super) len: u32,
    pub(super) edge0: u32,
    pub(super) links: (u32, u32),
}

/// A placed neighbour of a chain's point: φ(chain point `pos`) = φ(`neighbour`) + sign Δ[`edge`].
pub(super) struct Link {
    pub(super) pos: u32,
    pub(super) neighbour: u32,
    pub(super) edge: u32,
    pub(super) sign: f64,
}

/// One pass (horizontal or vertical chains) over a domain, in placement order.
pub(super) struct Pass {
    pub(super) chains: Vec<Chain>,
    pub(super) edges: Vec<u32>,
    pub(super) links: Vec<Link>,
}

/// A domain: its points (global flat indices, row-major over the domain's rectangle), the
/// piece (component) of each, and the two passes. Differences are indexed globally: the
/// x-difference of edge (k, i)-(k, i+1) at k (N-1) + i, the y-difference of (k, i)-(k+1, i)
/// at X + k N + i (X = N (N-1) x-differences first).
pub(super) struct Domain {
    /// Where this domain's values start in the one buffer of all domains' values.
    pub(super) offset: usize,
    /// The rectangle of points: first row and column, rows, columns.
    pub(super) r0: usize,
    pub(super) c0: usize,
    pub(super) rows: usize,
    pub(super) cols: usize,
    /// Every point valid and every difference known: solved by the square path's kernel
    /// (whole rows and columns, no index lists).
    pub(super) full: bool,
    pub(super) points: Vec<u32>,
    pub(super) piece: Vec<u32>,
    pub(super) pieces: usize,
    pub(super) first_node: usize,
    pub(super) horizontal: Pass,
    pub(super) vertical: Pass,
}

impl Domain {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        n: usize,
        r0: usize,
        c0: usize,
        rows: usize,
        cols: usize,
        mask: &[bool],
        known: &impl Fn(usize) -> bool,
        first_node: usize,
        offset: usize,
    ) -> Domain {
        let x_count = n * (n - 1);
        let points: Vec<u32> = (0..rows * cols).map(|l| ((r0 + l / cols) * n + c0 + l % cols) as u32).collect();
        let valid = |r: usize, c: usize| mask[(r0 + r) * n + c0 + c];
        // Difference index of the edge right of (r, c) and below (r, c), if known.
        let right = |r: usize, c: usize| {
            let d = (r0 + r) * (n - 1) + c0 + c;
            (c + 1 < cols && known(d)).then_some(d)
        };
        let down = |r: usize, c: usize| {
            let d = x_count + (r0 + r) * n + c0 + c;
            (r + 1 < rows && known(d)).then_some(d)
        };
        let mut uf = UnionFind::new(rows * cols);
        for r in 0..rows {
            for c in 0..cols {
                if right(r, c).is_some() {
                    uf.union(r * cols + c, r * cols + c + 1);
                }
                if down(r, c).is_some() {
                    uf.union(r * cols + c, (r + 1) * cols + c);
                }
            }
        }
        let mut piece = vec![u32::MAX; rows * cols];
        let mut pieces = 0;
        let mut root_piece = vec![u32::MAX; rows * cols];
        for (l, p) in piece.iter_mut().enumerate() {
            if valid(l / cols, l % cols) {
                let root = uf.find(l);
                if root_piece[root] == u32::MAX {
                    root_piece[root] = pieces;
                    pieces += 1;
                }
                *p = root_piece[root];
            }
        }
        // Horizontal chains: lines are rows; along = right; across (to line +1) = down.
        let horizontal = Pass::new(rows, cols, |line, pos| line * cols + pos, valid, right, down);
        let vertical = Pass::new(
            cols,
            rows,
            |line, pos| pos * cols + line,
            |line, pos| valid(pos, line),
            |line, pos| down(pos, line),
            |line, pos| right(pos, line),
        );
        let full = (0..rows * cols).all(|l| {
            let (r, c) = (l / cols, l % cols);
            valid(r, c) && (c + 1 == cols || right(r, c).is_some()) && (r + 1 == rows || down(r, c).is_some())
        });
        Domain {
            offset,
            r0,
            c0,
            rows,
            cols,
            full,
            points,
            piece,
            pieces: pieces as usize,
            first_node,
            horizontal,
            vertical,
        } // fmt: skip
    }

    /// The domain's phase (up to a piston per piece) into `values`.
    pub(super) fn solve(
        &self,
        diff: &[f64],
        values: &mut [f64],
        h: &mut Vec<f64>,
        means: &mut Vec<f64>,
        counts: &mut Vec<f64>,
    ) {
        self.horizontal.run(diff, values);
        h.clear();
        h.extend_from_slice(values);
        self.vertical.run(diff, values);
        // Align each piece's vertical result to the horizontal one, then average.
        means.clear();
        means.resize(self.pieces, 0.0);
        counts.clear();
        counts.resize(self.pieces, 0.0);
        for (l, &p) in self.piece.iter().enumerate() {
            if p != u32::MAX {
                means[p as usize] += h[l] - values[l];
                counts[p as usize] += 1.0;
            }
        }
        for (m, &c) in means.iter_mut().zip(counts.iter()) {
            *m /= c.max(1.0);
        }
        for (l, &p) in self.piece.iter().enumerate() {
            if p != u32::MAX {
                values[l] = 0.5 * (h[l] + values[l] + means[p as usize]);
            }
        }
    }
}

impl Pass {
    /// The chains of `lines` lines of `len` positions in placement order (see the module
    /// notes): `point(line, pos)` its local index, `along(line, pos)` the difference from
    /// pos to pos + 1 if known, `across(line, pos)` from (line, pos) to (line + 1, pos).
    fn new(
        lines: usize,
        len: usize,
        point: impl Fn(usize, usize) -> usize,
        valid: impl Fn(usize, usize) -> bool,
        along: impl Fn(usize, usize) -> Option<usize>,
        across: impl Fn(usize, usize) -> Option<usize>,
    ) -> Pass {
        // Runs of points joined by known differences: (line, first pos, length).
        let mut runs = Vec::new();
        for line in 0..lines {
            let mut pos = 0;
            while pos < len {
                if !valid(line, pos) {
                    pos += 1;
                    continue;
                }
                let start = pos;
                while along(line, pos).is_some() {
                    pos += 1;
                }
                runs.push((line, start, pos - start + 1));
                pos += 1;
            }
        }
        let mut placed_point = vec![false; lines * len];
        let mut placed = vec![false; runs.len()];
        let mut pass = Pass { chains: Vec::with_capacity(runs.len()), edges: Vec::new(), links: Vec::new() };
        let mut left = runs.len();
        while left > 0 {
            let mut progress = false;
            let order: Vec<usize> = (0..runs.len()).chain((0..runs.len()).rev()).collect();
            for &ri in &order {
                if placed[ri] {
                    continue;
                }
                let (line, start, count) = runs[ri];
                let mut links = Vec::new();
                for k in 0..count {
                    let pos = start + k;
                    if line > 0
                        && placed_point[point(line - 1, pos)]
                        && let Some(d) = across(line - 1, pos)
                    {
                        links.push(Link {
                            pos: k as u32,
                            neighbour: point(line - 1, pos) as u32,
                            edge: d as u32,
                            sign: 1.0,
                        });
                    }
                    if line + 1 < lines
                        && placed_point[point(line + 1, pos)]
                        && let Some(d) = across(line, pos)
                    {
                        links.push(Link {
                            pos: k as u32,
                            neighbour: point(line + 1, pos) as u32,
                            edge: d as u32,
                            sign: -1.0,
                        });
                    }
                }
                if links.is_empty() {
                    continue;
                }
                pass.push(runs[ri], &point, &along, links);
                for k in 0..count {
                    placed_point[point(line, start + k)] = true;
                }
                placed[ri] = true;
                left -= 1;
                progress = true;
            }
            if !progress {
                // Nothing left touches a placed point: a new piece starts here.
                let ri = placed.iter().position(|&p| !p).expect("runs left");
                let (line, start, count) = runs[ri];
                pass.push(runs[ri], &point, &along, Vec::new());
                for k in 0..count {
                    placed_point[point(line, start + k)] = true;
                }
                placed[ri] = true;
                left -= 1;
            }
        }
        pass
    }

    fn push(
        &mut self,
        (line, start, count): (usize, usize, usize),
        point: &impl Fn(usize, usize) -> usize,
        along: &impl Fn(usize, usize) -> Option<usize>,
        links: Vec<Link>,
    ) {
        let first = point(line, start);
        let step = if count > 1 { point(line, start + 1) - first } else { 1 };
        let edge0 = self.edges.len() as u32;
        for k in 0..count - 1 {
            self.edges.push(along(line, start + k).expect("a run's differences are known") as u32);
        }
        let l0 = self.links.len() as u32;
        self.links.extend(links);
        self.chains.push(Chain {
            start: first as u32,
            step: step as u32,
            len: count as u32,
            edge0,
            links: (l0, self.links.len() as u32),
        });
    }

    /// Every chain integrated and placed, in order, into `values` (local points).
    fn run(&self, diff: &[f64], values: &mut [f64]) {
        for chain in &self.chains {
            let (start, step) = (chain.start as usize, chain.step as usize);
            let edges = &self.edges[chain.edge0 as usize..][..chain.len as usize - 1];
            let mut v = 0.0;
            values[start] = 0.0;
            for (k, &e) in edges.iter().enumerate() {
                v += diff[e as usize];
                values[start + (k + 1) * step] = v;
            }
            let links = &self.links[chain.links.0 as usize..chain.links.1 as usize];
            if links.is_empty() {
                continue;
            }
            let mut offset = 0.0;
            for l in links {
                let here = values[start + l.pos as usize * step];
                offset += values[l.neighbour as usize] + l.sign * diff[l.edge as usize] - here;
            }
            offset /= links.len() as f64;
            for k in 0..chain.len as usize {
                values[start + k * step] += offset;
            }
        }
    }
}
