//! Intersection over union, accumulated over images.

/// Per-class intersection and union pixel counts over any number of images.
///
/// A pixel counts if its label is a class (`< classes`; [`crate::IGNORE_LABEL`] and any other
/// value are skipped) and, when a mask is given, the mask is true there (e.g. inside the LiDAR
/// field of view). Use one accumulator per region ("inside the field-of-view mask", "whole
/// image").
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IouAccumulator {
    intersection: Vec<u64>,
    union: Vec<u64>,
    pixels: u64,
}

impl IouAccumulator {
    /// An empty accumulator for `classes` classes.
    pub fn new(classes: usize) -> Self {
        IouAccumulator { intersection: vec![0; classes], union: vec![0; classes], pixels: 0 }
    }

    /// Adds one image (or a batch, concatenated): predicted and true labels per pixel, and an
    /// optional mask of the pixels to count.
    ///
    /// # Panics
    ///
    /// Panics if the lengths differ.
    pub fn update(&mut self, predictions: &[u8], labels: &[u8], mask: Option<&[bool]>) {
        assert_eq!(predictions.len(), labels.len(), "predictions and labels must have one value per pixel");
        if let Some(mask) = mask {
            assert_eq!(mask.len(), labels.len(), "the mask must have one value per pixel");
        }
        let classes = self.intersection.len();
        for (i, (&p, &l)) in predictions.iter().zip(labels).enumerate() {
            let (p, l) = (p as usize, l as usize);
            if l >= classes || mask.is_some_and(|m| !m[i]) {
                continue;
            }
            self.pixels += 1;
            self.union[l] += 1;
            if p == l {
                self.intersection[l] += 1;
            } else if p < classes {
                self.union[p] += 1;
            }
        }
    }

    /// Adds another accumulator's counts (e.g. one per worker).
    ///
    /// # Panics
    ///
    /// Panics if the class counts differ.
    pub fn merge(&mut self, other: &IouAccumulator) {
        assert_eq!(self.intersection.len(), other.intersection.len(), "class counts differ");
        for c in 0..self.intersection.len() {
            self.intersection[c] += other.intersection[c];
            self.union[c] += other.union[c];
        }
        self.pixels += other.pixels;
    }

    /// IoU per class; `None` for a class that appears in neither predictions nor labels.
    pub fn iou(&self) -> Vec<Option<f64>> {
        self.intersection
            .iter()
            .zip(&self.union)
            .map(|(&i, &u)| if u == 0 { None } else { Some(i as f64 / u as f64) })
            .collect()
    }

    /// Mean IoU over the classes that appear; `None` if no pixel was counted.
    pub fn miou(&self) -> Option<f64> {
        let present: Vec<f64> = self.iou().into_iter().flatten().collect();
        if present.is_empty() { None } else { Some(present.iter().sum::<f64>() / present.len() as f64) }
    }

    /// Pixels counted so far.
    pub fn pixels(&self) -> u64 {
        self.pixels
    }

    /// Per-class (intersection, union) counts.
    pub fn counts(&self) -> Vec<(u64, u64)> {
        self.intersection.iter().copied().zip(self.union.iter().copied()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_counts_labelled_masked_pixels_only() {
        let mut acc = IouAccumulator::new(2);
        // pixel:        0  1  2  3    4  5
        let predicted = [0, 0, 1, 1, 1, 0];
        let labels = [0, 1, 1, 1, 255, 0];
        let mask = [true, true, true, true, true, false];
        acc.update(&predicted, &labels, Some(&mask));
        // class 0: intersection {0}, union {0, 1} -> 1/2; class 1: intersection {2, 3}, union {1, 2, 3} -> 2/3
        assert_eq!(acc.counts(), vec![(1, 2), (2, 3)]);
        assert_eq!(acc.pixels(), 4);
        let miou = acc.miou().unwrap();
        assert!((miou - (0.5 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
    }

    #[test]
    fn a_class_absent_everywhere_is_left_out_of_the_mean() {
        let mut acc = IouAccumulator::new(2);
        acc.update(&[0, 0], &[0, 0], None);
        assert_eq!(acc.iou(), vec![Some(1.0), None]);
        assert_eq!(acc.miou(), Some(1.0));
        assert_eq!(IouAccumulator::new(2).miou(), None);
    }

    #[test]
    fn merging_equals_updating_with_both() {
        let (p1, l1, p2, l2) = ([0, 1, 1], [0, 0, 1], [1, 1], [1, 0]);
        let mut a = IouAccumulator::new(2);
        a.update(&p1, &l1, None);
        let mut b = IouAccumulator::new(2);
        b.update(&p2, &l2, None);
        a.merge(&b);
        let mut both = IouAccumulator::new(2);
        both.update(&[0, 1, 1, 1, 1], &[0, 0, 1, 1, 0], None);
        assert_eq!(a, both);
    }
}
