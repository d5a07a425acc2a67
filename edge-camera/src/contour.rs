//! Outer boundary tracing (Fig. 17, contour).

use crate::skeleton::Padded;

/// 8 directions, visually clockwise on an image whose y axis points down:
/// E, SE, S, SW, W, NW, N, NE.
const DIRS: [(i64, i64); 8] = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)];

fn dir_of(dx: i64, dy: i64) -> Option<usize> {
    DIRS.iter().position(|&d| d == (dx, dy))
}

/// Traces the outer boundary of the 8-connected component that contains the
/// local pixel `start`, which must be its topmost-leftmost pixel. The result
/// is visually clockwise and begins at `start` (Moore neighbour tracing with
/// Jacob's stopping rule).
pub fn trace_outer(img: &Padded, start: usize) -> Vec<usize> {
    let w = img.width as i64;
    let at = |p: usize, d: usize| -> usize { (p as i64 + DIRS[d].1 * w + DIRS[d].0) as usize };
    let mut boundary = vec![start];
    // Enter as if coming from the west neighbour, which is background because
    // `start` is the leftmost pixel of the top row.
    let mut backtrack = 4usize;
    let mut current = start;
    let mut first_move: Option<usize> = None;
    // Each boundary pixel is visited at most 4 times by an outer trace.
    let limit = img.data.len() * 4 + 8;
    for _ in 0..limit {
        let mut found = None;
        for k in 1..=8 {
            let d = (backtrack + k) % 8;
            if img.data[at(current, d)] != 0 {
                found = Some(d);
                break;
            }
        }
        let Some(d) = found else {
            // An isolated pixel.
            return boundary;
        };
        let next = at(current, d);
        // The neighbour checked just before `d` is background; it becomes the
        // backtrack point, expressed as a direction from `next`.
        let prev_bg = at(current, (d + 7) % 8);
        let (bx, by) = (
            (prev_bg % img.width) as i64 - (next % img.width) as i64,
            (prev_bg / img.width) as i64 - (next / img.width) as i64,
        );
        backtrack = dir_of(bx, by).unwrap_or((d + 4) % 8);
        if current == start {
            match first_move {
                None => first_move = Some(next),
                Some(first) if first == next => {
                    // Back at the start, leaving the same way: closed.
                    boundary.pop();
                    return boundary;
                }
                Some(_) => {}
            }
        }
        boundary.push(next);
        current = next;
    }
    boundary
}
