//! Zhang-Suen thinning and ordering of the skeleton into one path (Fig. 17, centerline).

use std::collections::VecDeque;

use crate::mask::{Mask, Roi};

/// Neighbour offsets in the order P2..P9 of Zhang and Suen (N, NE, E, SE, S, SW, W, NW).
const NEIGHBOURS: [(i64, i64); 8] = [(0, -1), (1, -1), (1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1)];

/// Deletion tables for the two sub-iterations, indexed by the 8-bit neighbourhood
/// (bit k = P(k+2)). Built once at compile time.
const ZS_TABLES: [[bool; 256]; 2] = build_tables();

const fn bit(code: usize, k: usize) -> usize {
    (code >> k) & 1
}

const fn build_tables() -> [[bool; 256]; 2] {
    let mut tables = [[false; 256]; 2];
    let mut code = 0usize;
    while code < 256 {
        let b = code.count_ones();
        let mut a = 0;
        let mut k = 0;
        while k < 8 {
            if bit(code, k) == 0 && bit(code, (k + 1) % 8) == 1 {
                a += 1;
            }
            k += 1;
        }
        // P2=bit(code, 0), P4=bit(code, 2), P6=bit(code, 4), P8=bit(code, 6).
        let base = b >= 2 && b <= 6 && a == 1;
        tables[0][code] = base && bit(code, 0) * bit(code, 2) * bit(code, 4) == 0 && bit(code, 2) * bit(code, 4) * bit(code, 6) == 0;
        tables[1][code] = base && bit(code, 0) * bit(code, 2) * bit(code, 6) == 0 && bit(code, 0) * bit(code, 4) * bit(code, 6) == 0;
        code += 1;
    }
    tables
}

/// A working copy of a region of interest with a one-pixel empty border, so
/// neighbour reads never leave the buffer.
#[derive(Debug, Default)]
pub struct Padded {
    pub width: usize,
    pub height: usize,
    /// Image coordinates of local pixel (1, 1).
    pub origin: (usize, usize),
    pub data: Vec<u8>,
}

impl Padded {
    pub fn load(&mut self, mask: &Mask, roi: Roi) {
        self.width = roi.x1 - roi.x0 + 3;
        self.height = roi.y1 - roi.y0 + 3;
        self.origin = (roi.x0, roi.y0);
        self.data.clear();
        self.data.resize(self.width * self.height, 0);
        for y in roi.y0..=roi.y1 {
            let src = &mask.data[y * mask.width + roi.x0..=y * mask.width + roi.x1];
            let dst_start = (y - roi.y0 + 1) * self.width + 1;
            self.data[dst_start..dst_start + src.len()].copy_from_slice(src);
        }
    }

    /// Image coordinates of a local index.
    #[inline]
    pub fn to_image(&self, idx: usize) -> (usize, usize) {
        let (lx, ly) = (idx % self.width, idx / self.width);
        (lx - 1 + self.origin.0, ly - 1 + self.origin.1)
    }

    #[inline]
    fn code(&self, idx: usize) -> usize {
        let w = self.width as i64;
        let mut code = 0usize;
        for (k, (dx, dy)) in NEIGHBOURS.iter().enumerate() {
            let n = (idx as i64 + dy * w + dx) as usize;
            code |= usize::from(self.data[n] != 0) << k;
        }
        code
    }

    #[inline]
    pub fn neighbours(&self, idx: usize) -> impl Iterator<Item = usize> + '_ {
        let w = self.width as i64;
        NEIGHBOURS.iter().filter_map(move |(dx, dy)| {
            let n = (idx as i64 + dy * w + dx) as usize;
            (self.data[n] != 0).then_some(n)
        })
    }
}

/// Thins the padded mask in place to a one-pixel-wide skeleton (Zhang-Suen).
/// Returns the skeleton's local indices.
pub fn thin(img: &mut Padded, candidates: &mut Vec<usize>, deletions: &mut Vec<usize>) -> Vec<usize> {
    candidates.clear();
    candidates.extend(img.data.iter().enumerate().filter(|&(_, &v)| v != 0).map(|(i, _)| i));
    loop {
        let mut changed = false;
        for table in &ZS_TABLES {
            deletions.clear();
            for &idx in candidates.iter() {
                if img.data[idx] != 0 && table[img.code(idx)] {
                    deletions.push(idx);
                }
            }
            changed |= !deletions.is_empty();
            for &idx in deletions.iter() {
                img.data[idx] = 0;
            }
            candidates.retain(|&i| img.data[i] != 0);
        }
        if !changed {
            break;
        }
    }
    candidates.clone()
}

/// One connected piece of skeleton reduced to its longest path (spurs dropped),
/// as image pixel coordinates.
pub type PixelPath = Vec<(usize, usize)>;

/// Splits the skeleton into 8-connected components and keeps, for each, its
/// longest shortest path; side branches (spurs) are dropped this way.
pub fn component_paths(img: &Padded, skeleton: &[usize], min_len: usize, dist: &mut Vec<i32>, parent: &mut Vec<usize>) -> Vec<PixelPath> {
    dist.clear();
    dist.resize(img.data.len(), -1);
    parent.clear();
    parent.resize(img.data.len(), usize::MAX);
    let mut component_id = vec![0u32; 0];
    component_id.resize(img.data.len(), 0);
    let mut paths = Vec::new();
    let mut queue = VecDeque::new();
    let mut next_id = 1u32;
    let mut members = Vec::new();
    for &seed in skeleton {
        if component_id[seed] != 0 {
            continue;
        }
        // Collect the component.
        members.clear();
        queue.clear();
        queue.push_back(seed);
        component_id[seed] = next_id;
        while let Some(p) = queue.pop_front() {
            members.push(p);
            for n in img.neighbours(p) {
                if component_id[n] == 0 {
                    component_id[n] = next_id;
                    queue.push_back(n);
                }
            }
        }
        next_id += 1;
        if members.len() < min_len {
            continue;
        }
        // Two BFS sweeps: the farthest pixel from anywhere is one end of the
        // longest path, and the farthest from it is the other.
        let a = farthest(img, seed, &members, dist, parent);
        let b = farthest(img, a, &members, dist, parent);
        let mut path = Vec::new();
        let mut p = b;
        while p != usize::MAX {
            path.push(img.to_image(p));
            if p == a {
                break;
            }
            p = parent[p];
        }
        if path.len() >= min_len {
            paths.push(path);
        }
    }
    paths
}

fn farthest(img: &Padded, from: usize, members: &[usize], dist: &mut [i32], parent: &mut [usize]) -> usize {
    for &m in members {
        dist[m] = -1;
        parent[m] = usize::MAX;
    }
    let mut queue = VecDeque::new();
    dist[from] = 0;
    queue.push_back(from);
    let mut last = from;
    while let Some(p) = queue.pop_front() {
        last = p;
        for n in img.neighbours(p) {
            if dist[n] < 0 {
                dist[n] = dist[p] + 1;
                parent[n] = p;
                queue.push_back(n);
            }
        }
    }
    last
}

/// A piece of the ordered path between two fragments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bridge {
    /// Index in the ordered path of the last pixel before the gap.
    pub after: usize,
    pub length_px: f64,
}

/// Chains fragments into one path that starts at the end nearest `anchor`,
/// each time continuing with the nearest free fragment end within `max_gap_px`.
/// Returns the path, the bridges it crossed and how many fragments were left out.
pub fn chain(mut fragments: Vec<PixelPath>, anchor: (f64, f64), max_gap_px: f64) -> (PixelPath, Vec<Bridge>, usize) {
    let dist = |a: (usize, usize), b: (f64, f64)| ((a.0 as f64 - b.0).powi(2) + (a.1 as f64 - b.1).powi(2)).sqrt();
    let mut path: PixelPath = Vec::new();
    let mut bridges = Vec::new();
    if fragments.is_empty() {
        return (path, bridges, 0);
    }
    // Start: the fragment end nearest the anchor.
    let mut best = (f64::INFINITY, 0usize, false);
    for (i, f) in fragments.iter().enumerate() {
        let (Some(&first), Some(&last)) = (f.first(), f.last()) else { continue };
        let (d0, d1) = (dist(first, anchor), dist(last, anchor));
        if d0 < best.0 {
            best = (d0, i, false);
        }
        if d1 < best.0 {
            best = (d1, i, true);
        }
    }
    let mut current = fragments.swap_remove(best.1);
    if best.2 {
        current.reverse();
    }
    path.extend(current);
    while let Some(&end) = path.last() {
        let endf = (end.0 as f64, end.1 as f64);
        let mut best: Option<(f64, usize, bool)> = None;
        for (i, f) in fragments.iter().enumerate() {
            let (Some(&first), Some(&last)) = (f.first(), f.last()) else { continue };
            for (d, rev) in [(dist(first, endf), false), (dist(last, endf), true)] {
                if d <= max_gap_px && best.is_none_or(|b| d < b.0) {
                    best = Some((d, i, rev));
                }
            }
        }
        let Some((d, i, rev)) = best else { break };
        let mut next = fragments.swap_remove(i);
        if rev {
            next.reverse();
        }
        bridges.push(Bridge { after: path.len() - 1, length_px: d });
        path.extend(next);
    }
    (path, bridges, fragments.len())
}

/// Extends a path end straight on, along its last `look_back` pixels, while it
/// stays inside the mask: thinning eats about half the object's width at each end.
pub fn extend_end(path: &mut PixelPath, mask: &Mask, look_back: usize, max_steps: usize) {
    let n = path.len();
    if n < 2 {
        return;
    }
    let end = path[n - 1];
    let back = path[n - 1 - look_back.min(n - 1)];
    let (dx, dy) = (end.0 as f64 - back.0 as f64, end.1 as f64 - back.1 as f64);
    let len = (dx * dx + dy * dy).sqrt();
    if len < 1e-9 {
        return;
    }
    let (ux, uy) = (dx / len, dy / len);
    let mut last = end;
    for step in 1..=max_steps {
        let x = (end.0 as f64 + ux * step as f64).round() as i64;
        let y = (end.1 as f64 + uy * step as f64).round() as i64;
        if !mask.get_signed(x, y) {
            break;
        }
        let p = (x as usize, y as usize);
        if p != last {
            path.push(p);
            last = p;
        }
    }
}
