//! `_enforce_label_connectivity_cython` for a 2-D image, and plain relabelling.

use super::assign::UNSET;

/// Relabels `labels` (`width * height`, row-major) into 4-connected segments as skimage does:
/// pixels in raster order start a breadth-first search over their label (neighbours right, left,
/// down, up) that stops at `max_size` pixels; a segment of fewer than `min_size` pixels takes the
/// label of the last already-labelled neighbouring segment the search met, the others get the next
/// new label. Returns the labels (`0..count`, each a 4-connected region) and `count`.
///
/// The search order matters only for segments cut at `max_size` and for which neighbour a small
/// segment joins. So the 4-connected pieces are first found fast from runs of equal labels; a
/// piece of at least `min_size` pixels just takes the next label, a smaller one is searched
/// exactly as skimage searches it. If any piece reaches `max_size`, the whole image goes through
/// the search ([`enforce_by_search`]), as skimage does.
pub(super) fn enforce(
    labels: &[u32],
    width: usize,
    height: usize,
    min_size: usize,
    max_size: usize,
) -> (Vec<u32>, usize) {
    let n = width * height;
    let max_size = max_size.max(1);
    let pieces = Pieces::of(labels, width, height);
    if pieces.size.iter().any(|&s| s as usize >= max_size) || labels.contains(&UNSET) {
        return enforce_by_search(labels, width, height, min_size, max_size);
    }
    // Output label of each piece (indexed by its root run), UNSET until its first pixel is reached.
    let mut piece_label = vec![UNSET; pieces.root.len()];
    // Marks the pixels of the small piece being searched.
    let mut searched = vec![false; n];
    let mut queue: Vec<(u32, u32)> = Vec::with_capacity(min_size.min(n));
    let mut current: u32 = 0;
    for run in 0..pieces.root.len() {
        let piece = pieces.root[run] as usize;
        if piece_label[piece] != UNSET {
            continue;
        }
        if pieces.size[piece] as usize >= min_size {
            piece_label[piece] = current;
            current += 1;
            continue;
        }
        // A small piece: skimage's search from its first pixel, for the neighbour it joins.
        let start = pieces.start[run] as usize;
        let mut adjacent = current;
        searched[start] = true;
        queue.clear();
        queue.push(((start / width) as u32, (start % width) as u32));
        let mut visited = 0;
        while visited < queue.len() {
            let (y, x) = queue[visited];
            let (y, x) = (y as usize, x as usize);
            let p = y * width + x;
            let neighbours = [
                (x + 1 < width, p + 1, y, x + 1),
                (x > 0, p.wrapping_sub(1), y, x.wrapping_sub(1)),
                (y + 1 < height, p + width, y + 1, x),
                (y > 0, p.wrapping_sub(width), y.wrapping_sub(1), x),
            ];
            for (inside, q, yy, xx) in neighbours {
                if !inside {
                    continue;
                }
                let other = pieces.piece_of[q] as usize;
                if other == piece {
                    if !searched[q] {
                        searched[q] = true;
                        queue.push((yy as u32, xx as u32));
                    }
                } else if piece_label[other] != UNSET && piece_label[other] != current {
                    adjacent = piece_label[other];
                }
            }
            visited += 1;
        }
        piece_label[piece] = adjacent;
    }
    let mut out = vec![0u32; n];
    for (run, (&start, &end)) in pieces.start.iter().zip(&pieces.end).enumerate() {
        out[start as usize..end as usize].fill(piece_label[pieces.root[run] as usize]);
    }
    (out, (current as usize).max(1))
}

/// The 4-connected pieces of a label map, found from runs of equal labels along rows.
struct Pieces {
    /// Pixel range `start..end` of each run, in raster order.
    start: Vec<u32>,
    end: Vec<u32>,
    /// The piece of each run: the index of its piece's first run.
    root: Vec<u32>,
    /// Pixels in each piece, indexed by root run.
    size: Vec<u32>,
    /// The piece (root run) of each pixel.
    piece_of: Vec<u32>,
}

impl Pieces {
    fn of(labels: &[u32], width: usize, height: usize) -> Pieces {
        let (mut start, mut end) = (Vec::new(), Vec::new());
        let mut row_first = Vec::with_capacity(height + 1);
        for y in 0..height {
            row_first.push(start.len());
            let row = &labels[y * width..(y + 1) * width];
            let mut x = 0;
            while x < width {
                let mut e = x + 1;
                while e < width && row[e] == row[x] {
                    e += 1;
                }
                start.push((y * width + x) as u32);
                end.push((y * width + e) as u32);
                x = e;
            }
        }
        row_first.push(start.len());
        // Union-find over runs; the root is always the smallest run index, the piece's first run.
        let mut parent: Vec<u32> = (0..start.len() as u32).collect();
        fn find(parent: &mut [u32], mut i: u32) -> u32 {
            while parent[i as usize] != i {
                let up = parent[parent[i as usize] as usize];
                parent[i as usize] = up;
                i = up;
            }
            i
        }
        for y in 1..height {
            let (above, here) = (row_first[y - 1]..row_first[y], row_first[y]..row_first[y + 1]);
            let (mut i, mut j) = (above.start, here.start);
            while i < above.end && j < here.end {
                // Columns of the two runs; they touch when their column ranges overlap.
                let (a0, a1) = (start[i] as usize - (y - 1) * width, end[i] as usize - (y - 1) * width);
                let (b0, b1) = (start[j] as usize - y * width, end[j] as usize - y * width);
                if a0 < b1 && b0 < a1 && labels[start[i] as usize] == labels[start[j] as usize] {
                    let (ri, rj) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                    let (lo, hi) = (ri.min(rj), ri.max(rj));
                    parent[hi as usize] = lo;
                }
                if a1 <= b1 {
                    i += 1;
                } else {
                    j += 1;
                }
            }
        }
        let root: Vec<u32> = (0..start.len() as u32).map(|i| find(&mut parent, i)).collect();
        let mut size = vec![0u32; start.len()];
        let mut piece_of = vec![0u32; labels.len()];
        for (run, &r) in root.iter().enumerate() {
            size[r as usize] += end[run] - start[run];
            piece_of[start[run] as usize..end[run] as usize].fill(r);
        }
        Pieces { start, end, root, size, piece_of }
    }
}

/// skimage's search over the whole image (the reference for [`enforce`]).
pub(super) fn enforce_by_search(
    labels: &[u32],
    width: usize,
    height: usize,
    min_size: usize,
    max_size: usize,
) -> (Vec<u32>, usize) {
    let n = width * height;
    let max_size = max_size.max(1);
    let mut out = vec![UNSET; n];
    // (y, x) of the pixels of the segment being searched, in visiting order.
    let mut queue: Vec<(u32, u32)> = Vec::with_capacity(max_size.min(n));
    let mut current: u32 = 0;
    for start in 0..n {
        if out[start] != UNSET || labels[start] == UNSET {
            continue;
        }
        let label = labels[start];
        let mut adjacent = current;
        out[start] = current;
        queue.clear();
        queue.push(((start / width) as u32, (start % width) as u32));
        let mut visited = 0;
        'search: while visited < queue.len() && queue.len() < max_size {
            let (y, x) = queue[visited];
            let (y, x) = (y as usize, x as usize);
            let p = y * width + x;
            // Right, left, down, up, as skimage's neighbour table.
            let neighbours = [
                (x + 1 < width, p + 1, y, x + 1),
                (x > 0, p.wrapping_sub(1), y, x.wrapping_sub(1)),
                (y + 1 < height, p + width, y + 1, x),
                (y > 0, p.wrapping_sub(width), y.wrapping_sub(1), x),
            ];
            for (inside, q, yy, xx) in neighbours {
                if !inside {
                    continue;
                }
                let seen = out[q];
                if seen == UNSET && labels[q] == label {
                    out[q] = current;
                    queue.push((yy as u32, xx as u32));
                    if queue.len() >= max_size {
                        break 'search;
                    }
                } else if seen != UNSET && seen != current {
                    adjacent = seen;
                }
            }
            visited += 1;
        }
        if queue.len() < min_size {
            for &(y, x) in &queue {
                out[y as usize * width + x as usize] = adjacent;
            }
        } else {
            current += 1;
        }
    }
    // A segment that found no labelled neighbour keeps `current` without counting it; that is only
    // possible while `current` is still 0 (the segment at the first pixel), so at least one label.
    (out, (current as usize).max(1))
}

/// Renumbers the labels in use to `0..count`, in order of their first pixel.
pub(super) fn compact(labels: &[u32]) -> (Vec<u32>, usize) {
    let size = labels.iter().filter(|&&l| l != UNSET).max().map_or(0, |&m| m as usize + 1);
    let mut map = vec![UNSET; size];
    let mut count = 0u32;
    let out = labels
        .iter()
        .map(|&l| {
            let slot = &mut map[l as usize];
            if *slot == UNSET {
                *slot = count;
                count += 1;
            }
            *slot
        })
        .collect();
    (out, count as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_label_split_in_two_becomes_two_segments() {
        #[rustfmt::skip]
        let labels = [
            0, 0, 1, 0, 0,
            0, 0, 1, 0, 0,
        ];
        let (out, count) = enforce(&labels, 5, 2, 0, 100);
        assert_eq!(out, vec![0, 0, 1, 2, 2, 0, 0, 1, 2, 2]);
        assert_eq!(count, 3);
    }

    #[test]
    fn a_small_piece_joins_the_last_neighbour_it_touched() {
        #[rustfmt::skip]
        let labels = [
            0, 0, 0, 1, 1, 1,
            0, 0, 2, 1, 1, 1,
            0, 0, 0, 1, 1, 1,
        ];
        // The lone 2 is reached after both big segments; it checks right (1), left, down, up (0).
        let (out, count) = enforce(&labels, 6, 3, 2, 100);
        assert_eq!(count, 2);
        assert_eq!(out[8], 0);
        assert_eq!(out[9], 1);
    }

    #[test]
    fn a_segment_larger_than_max_size_is_cut() {
        let labels = [0u32; 10];
        let (out, count) = enforce(&labels, 10, 1, 0, 4);
        assert_eq!(out, vec![0, 0, 0, 0, 1, 1, 1, 1, 2, 2]);
        assert_eq!(count, 3);
    }

    #[test]
    fn the_fast_relabelling_matches_the_search_on_ragged_label_maps() {
        // Blotchy maps with many small pieces, the case where search order matters.
        let mut state = 12345u64;
        let mut next = move || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 33) as u32
        };
        for (w, h) in [(1, 1), (7, 1), (1, 9), (13, 11), (40, 30)] {
            for _ in 0..20 {
                let labels: Vec<u32> = (0..w * h)
                    .map(|i| {
                        let (y, x) = (i / w, i % w);
                        // Coarse blocks, with some pixels flipped to a neighbour block's label.
                        let block = (y / 4 * 16 + x / 5) as u32;
                        if next() % 4 == 0 { block + 1 } else { block }
                    })
                    .collect();
                for (min_size, max_size) in [(0, 10_000), (3, 10_000), (8, 10_000), (3, 6)] {
                    assert_eq!(
                        enforce(&labels, w, h, min_size, max_size),
                        enforce_by_search(&labels, w, h, min_size, max_size),
                        "{w}x{h}, sizes {min_size}..{max_size}"
                    );
                }
            }
        }
    }

    #[test]
    fn compact_numbers_labels_by_first_pixel() {
        assert_eq!(compact(&[7, 7, 3, 9, 3]), (vec![0, 0, 1, 2, 1], 3));
    }
}
