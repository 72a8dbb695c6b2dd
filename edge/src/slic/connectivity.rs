//! `_enforce_label_connectivity_cython` for a 2-D image, and plain relabelling.

use super::assign::UNSET;

/// Relabels `labels` (`width * height`, row-major) into 4-connected segments as skimage does:
/// pixels in raster order start a breadth-first search over their label (neighbours right, left,
/// down, up) that stops at `max_size` pixels; a segment of fewer than `min_size` pixels takes the
/// label of the last already-labelled neighbouring segment the search met, the others get the next
/// new label. Returns the labels (`0..count`, each a 4-connected region) and `count`.
pub(super) fn enforce(labels: &[u32], width: usize, height: usize, min_size: usize, max_size: usize) -> (Vec<u32>, usize) {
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
            let neighbours = [
                (x + 1 < width).then(|| (y, x + 1)),
                (x > 0).then(|| (y, x - 1)),
                (y + 1 < height).then(|| (y + 1, x)),
                (y > 0).then(|| (y - 1, x)),
            ];
            for (yy, xx) in neighbours.into_iter().flatten() {
                let q = yy * width + xx;
                if labels[q] == label && out[q] == UNSET {
                    out[q] = current;
                    queue.push((yy as u32, xx as u32));
                    if queue.len() >= max_size {
                        break 'search;
                    }
                } else if out[q] != UNSET && out[q] != current {
                    adjacent = out[q];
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
    fn compact_numbers_labels_by_first_pixel() {
        assert_eq!(compact(&[7, 7, 3, 9, 3]), (vec![0, 0, 1, 2, 1], 3));
    }
}
