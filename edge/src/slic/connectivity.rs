//! `_enforce_label_connectivity_cython` for a 2-D image, and plain relabelling.

use super::assign::UNSET;
use rayon::prelude::*;

/// How many of a small piece's last neighbour checks are kept from the parallel search; when none
/// of them finds a labelled neighbour, the piece is searched again in order.
const LAST_CHECKS: usize = 8;

/// Relabels `labels` (`width * height`, row-major) into 4-connected segments as skimage does:
/// pixels in raster order start a breadth-first search over their label (neighbours right, left,
/// down, up) that stops at `max_size` pixels; a segment of fewer than `min_size` pixels takes the
/// label of the last already-labelled neighbouring segment the search met, the others get the next
/// new label. Returns the labels (`0..count`, each a 4-connected region) and `count`.
///
/// The search order matters only for segments cut at `max_size` and for which neighbour a small
/// segment joins. So the 4-connected pieces are first found from runs of equal labels (in
/// parallel, by rows); a piece of `min_size..max_size` pixels just takes the next label when its
/// first pixel comes up. A smaller piece is searched in parallel beforehand, in skimage's order,
/// keeping the last few neighbours it checks; when its turn comes, the last of those that is
/// labelled by then gives its label (a piece whose kept checks find none is searched again, in
/// turn). Pieces of `max_size` or more are searched pixel by pixel, in turn, exactly as skimage
/// does. The tests check it against skimage's loop as it is (`enforce_by_search`).
pub(super) fn enforce(
    labels: Vec<u32>,
    width: usize,
    height: usize,
    min_size: usize,
    max_size: usize,
) -> (Vec<u32>, usize) {
    let n = width * height;
    let max_size = max_size.max(1);
    // Every pixel has a label (the k-means sees to it); only skimage's loop skips unlabelled ones.
    debug_assert!(!labels.contains(&UNSET), "every pixel labelled");
    // The label buffer becomes the piece of each pixel, and then the output.
    let pieces = Pieces::of(labels, width, height);
    let big = |piece: usize| pieces.size[piece] as usize >= max_size;
    let small = |piece: usize| (pieces.size[piece] as usize) < min_size && !big(piece);

    // The small pieces' searches, in parallel: the neighbours they check outside the piece (pixel
    // and piece), last first.
    let small_roots: Vec<u32> =
        (0..pieces.start.len() as u32).filter(|&r| pieces.root[r as usize] == r && small(r as usize)).collect();
    let chunk = small_roots.len().div_ceil(rayon::current_num_threads() * 4).max(64);
    let last_checks: Vec<[(u32, u32); LAST_CHECKS]> = small_roots
        .par_chunks(chunk)
        .flat_map_iter(|roots| {
            let (mut queue, mut seen) = (Vec::new(), vec![false; n]);
            roots
                .iter()
                .map(|&root| {
                    let mut last = [(UNSET, UNSET); LAST_CHECKS];
                    let mut kept = 0;
                    search_piece(
                        &pieces,
                        width,
                        height,
                        pieces.start[root as usize] as usize,
                        &mut queue,
                        &mut seen,
                        |q, other| {
                            last[kept % LAST_CHECKS] = (q as u32, other);
                            kept += 1;
                        },
                    );
                    for &(p, _) in &queue {
                        seen[p as usize] = false;
                    }
                    // Newest first.
                    let mut ordered = [(UNSET, UNSET); LAST_CHECKS];
                    for (i, slot) in ordered.iter_mut().enumerate().take(kept.min(LAST_CHECKS)) {
                        *slot = last[(kept - 1 - i) % LAST_CHECKS];
                    }
                    ordered
                })
                .collect::<Vec<_>>()
        })
        .collect();

    // In turn: each piece's label, by root run; pixels of big pieces in `out`, as label + 1 (0 for
    // none yet: zeroed memory is only mapped where a big piece is).
    let mut piece_label = vec![UNSET; pieces.start.len()];
    let mut out = vec![0u32; if pieces.size.iter().any(|&s| s as usize >= max_size) { n } else { 0 }];
    // The label so far of pixel `q` of piece `piece`.
    let label_of = |q: usize, piece: usize, piece_label: &[u32], out: &[u32]| {
        if big(piece) { out[q].wrapping_sub(1) } else { piece_label[piece] }
    };
    let mut queue: Vec<(u32, u32)> = Vec::with_capacity(max_size.min(n));
    // For the rare small piece searched again in turn.
    let (mut pixels, mut marks) = (Vec::new(), Vec::new());
    let mut next_small = 0;
    let mut current: u32 = 0;
    for run in 0..pieces.start.len() {
        let piece = pieces.root[run] as usize;
        if !big(piece) {
            if piece_label[piece] != UNSET {
                continue;
            }
            if !small(piece) {
                piece_label[piece] = current;
                current += 1;
                continue;
            }
            let checks = &last_checks[next_small];
            next_small += 1;
            let found = checks
                .iter()
                .take_while(|&&(q, _)| q != UNSET)
                .map(|&(q, other)| label_of(q as usize, other as usize, &piece_label, &out))
                .find(|&l| l != UNSET && l != current);
            let kept_all = checks[LAST_CHECKS - 1].0 == UNSET;
            let adjacent = match found {
                Some(label) => label,
                None if kept_all => current,
                None => {
                    // More checks than kept and none of the last ones labelled: search in turn.
                    let mut adjacent = current;
                    marks.resize(n, false);
                    search_piece(
                        &pieces,
                        width,
                        height,
                        pieces.start[piece] as usize,
                        &mut pixels,
                        &mut marks,
                        |q, other| {
                            let l = label_of(q, other as usize, &piece_label, &out);
                            if l != UNSET && l != current {
                                adjacent = l;
                            }
                        },
                    );
                    for &(p, _) in &pixels {
                        marks[p as usize] = false;
                    }
                    adjacent
                }
            };
            piece_label[piece] = adjacent;
            continue;
        }
        // A big piece: skimage's search from each of its pixels not labelled yet.
        for start in pieces.start[run] as usize..pieces.end[run] as usize {
            if out[start] != 0 {
                continue;
            }
            let mut adjacent = current;
            out[start] = current + 1;
            queue.clear();
            queue.push(((start / width) as u32, (start % width) as u32));
            let mut visited = 0;
            'search: while visited < queue.len() && queue.len() < max_size {
                let (y, x) = queue[visited];
                let (y, x) = (y as usize, x as usize);
                let p = y * width + x;
                for (inside, q, yy, xx) in neighbours(p, y, x, width, height) {
                    if !inside {
                        continue;
                    }
                    let other = pieces.piece_of[q] as usize;
                    let same = other == piece;
                    let seen = label_of(q, other, &piece_label, &out);
                    if same && seen == UNSET {
                        out[q] = current + 1;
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
                    out[y as usize * width + x as usize] = adjacent + 1;
                }
            } else {
                current += 1;
            }
        }
    }
    let mut labels = pieces.piece_of;
    labels.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        for (x, label) in row.iter_mut().enumerate() {
            let piece = *label as usize;
            *label = if pieces.size[piece] as usize >= max_size { out[y * width + x] - 1 } else { piece_label[piece] };
        }
    });
    // A segment that found no labelled neighbour keeps `current` without counting it; that is only
    // possible while `current` is still 0 (the segment at the first pixel), so at least one label.
    (labels, (current as usize).max(1))
}

/// The 4-neighbours of pixel `p` at `(y, x)` in skimage's order (right, left, down, up), each with
/// whether it is inside the image.
#[inline(always)]
fn neighbours(p: usize, y: usize, x: usize, width: usize, height: usize) -> [(bool, usize, usize, usize); 4] {
    [
        (x + 1 < width, p + 1, y, x + 1),
        (x > 0, p.wrapping_sub(1), y, x.wrapping_sub(1)),
        (y + 1 < height, p + width, y + 1, x),
        (y > 0, p.wrapping_sub(width), y.wrapping_sub(1), x),
    ]
}

/// skimage's breadth-first search of a whole piece from `start` (its first pixel): `check` gets,
/// in the search's order, every neighbour outside the piece it looks at, and that neighbour's
/// piece. `queue` ends holding the piece's pixels (and their columns), each marked in `seen` (the
/// caller clears them).
fn search_piece(
    pieces: &Pieces,
    width: usize,
    height: usize,
    start: usize,
    queue: &mut Vec<(u32, u32)>,
    seen: &mut [bool],
    mut check: impl FnMut(usize, u32),
) {
    let n = width * height;
    let piece = pieces.piece_of[start];
    queue.clear();
    queue.push((start as u32, (start % width) as u32));
    seen[start] = true;
    let mut visited = 0;
    while visited < queue.len() {
        let (p, x) = queue[visited];
        let (p, x) = (p as usize, x as usize);
        // Right, left, down, up.
        let around = [
            (x + 1 < width, p + 1, x + 1),
            (x > 0, p.wrapping_sub(1), x.wrapping_sub(1)),
            (p + width < n, p + width, x),
            (p >= width, p.wrapping_sub(width), x),
        ];
        for (inside, q, qx) in around {
            if !inside {
                continue;
            }
            let other = pieces.piece_of[q];
            if other == piece {
                if !seen[q] {
                    seen[q] = true;
                    queue.push((q as u32, qx as u32));
                }
            } else {
                check(q, other);
            }
        }
        visited += 1;
    }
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
    /// The pieces of `labels`, whose buffer becomes [`Pieces::piece_of`].
    fn of(mut labels: Vec<u32>, width: usize, height: usize) -> Pieces {
        // Runs, counted and then written row by row in parallel.
        let counts: Vec<u32> = labels
            .par_chunks(width)
            .map(|row| 1 + row.windows(2).filter(|pair| pair[0] != pair[1]).count() as u32)
            .collect();
        let mut row_first = vec![0usize; height + 1];
        for y in 0..height {
            row_first[y + 1] = row_first[y] + counts[y] as usize;
        }
        let runs = row_first[height];
        let (mut start, mut end, mut label) = (vec![0u32; runs], vec![0u32; runs], vec![0u32; runs]);
        split_by_rows(&mut start, &row_first)
            .into_par_iter()
            .zip(split_by_rows(&mut end, &row_first))
            .zip(split_by_rows(&mut label, &row_first))
            .enumerate()
            .for_each(|(y, ((start, end), label))| {
                let row = &labels[y * width..(y + 1) * width];
                let mut i = 0;
                start[0] = (y * width) as u32;
                label[0] = row[0];
                for x in 1..width {
                    if row[x] != row[x - 1] {
                        end[i] = (y * width + x) as u32;
                        i += 1;
                        start[i] = (y * width + x) as u32;
                        label[i] = row[x];
                    }
                }
                end[i] = ((y + 1) * width) as u32;
            });
        // Union-find over runs, the root always the smallest run index (the piece's first run):
        // the two halves of the image in parallel, then the rows where they meet.
        let mut parent: Vec<u32> = (0..runs as u32).collect();
        let middle = height / 2;
        {
            let (top, bottom) = parent.split_at_mut(row_first[middle]);
            let offset = row_first[middle];
            rayon::join(
                || union_rows(top, 0, &label, width, &start, &end, &row_first, 1..middle),
                || union_rows(bottom, offset, &label, width, &start, &end, &row_first, middle + 1..height),
            );
        }
        if middle > 0 {
            union_rows(&mut parent, 0, &label, width, &start, &end, &row_first, middle..middle + 1);
        }
        // A parent is never after its child, so one pass in order leaves every run at its root.
        for i in 0..runs {
            parent[i] = parent[parent[i] as usize];
        }
        let root = parent;
        let mut size = vec![0u32; runs];
        for run in 0..runs {
            size[root[run] as usize] += end[run] - start[run];
        }
        labels.par_chunks_mut(width).enumerate().for_each(|(y, out)| {
            for run in row_first[y]..row_first[y + 1] {
                let (a, b) = (start[run] as usize - y * width, end[run] as usize - y * width);
                out[a..b].fill(root[run]);
            }
        });
        Pieces { start, end, root, size, piece_of: labels }
    }
}

/// `data` cut into the per-row pieces `row_first[y]..row_first[y + 1]`.
fn split_by_rows<'a>(mut data: &'a mut [u32], row_first: &[usize]) -> Vec<&'a mut [u32]> {
    let mut rows = Vec::with_capacity(row_first.len() - 1);
    for y in 0..row_first.len() - 1 {
        let (row, rest) = data.split_at_mut(row_first[y + 1] - row_first[y]);
        rows.push(row);
        data = rest;
    }
    rows
}

/// Joins the runs of each row in `rows` with the touching runs of equal label in the row above.
/// `parent` holds runs `offset..`; every run it links lies in it.
#[allow(clippy::too_many_arguments)]
fn union_rows(
    parent: &mut [u32],
    offset: usize,
    label: &[u32],
    width: usize,
    start: &[u32],
    end: &[u32],
    row_first: &[usize],
    rows: std::ops::Range<usize>,
) {
    fn find(parent: &mut [u32], offset: usize, mut i: u32) -> u32 {
        loop {
            let up = parent[i as usize - offset];
            if up == i {
                return i;
            }
            let grand = parent[up as usize - offset];
            parent[i as usize - offset] = grand;
            i = grand;
        }
    }
    for y in rows {
        let (above, here) = (row_first[y - 1]..row_first[y], row_first[y]..row_first[y + 1]);
        let (mut i, mut j) = (above.start, here.start);
        while i < above.end && j < here.end {
            let (a1, b1) = (end[i] as usize - (y - 1) * width, end[j] as usize - y * width);
            let (a0, b0) = (start[i] as usize - (y - 1) * width, start[j] as usize - y * width);
            if a0 < b1 && b0 < a1 && label[i] == label[j] {
                let (ri, rj) = (find(parent, offset, i as u32), find(parent, offset, j as u32));
                let (lo, hi) = (ri.min(rj), ri.max(rj));
                parent[hi as usize - offset] = lo;
            }
            if a1 <= b1 {
                i += 1;
            } else {
                j += 1;
            }
        }
    }
}

/// skimage's search over the whole image as it is: the reference [`enforce`] is tested against.
#[cfg(test)]
fn enforce_by_search(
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
        let (out, count) = enforce(labels.to_vec(), 5, 2, 0, 100);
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
        let (out, count) = enforce(labels.to_vec(), 6, 3, 2, 100);
        assert_eq!(count, 2);
        assert_eq!(out[8], 0);
        assert_eq!(out[9], 1);
    }

    #[test]
    fn a_segment_larger_than_max_size_is_cut() {
        let labels = [0u32; 10];
        let (out, count) = enforce(labels.to_vec(), 10, 1, 0, 4);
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
                        enforce(labels.clone(), w, h, min_size, max_size),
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
