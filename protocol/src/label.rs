//! A per-pixel background/foreground label image, the training target of the segmentation net.

use image::{GrayImage, ImageFormat};
use std::io::Cursor;

/// Row-major labels, one byte a pixel: [`LabelMask::BACKGROUND`], [`LabelMask::FOREGROUND`] or
/// [`LabelMask::IGNORE`]. No other value is ever stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LabelMask {
    width: u32,
    height: u32,
    labels: Vec<u8>,
}

#[derive(Debug, thiserror::Error)]
pub enum LabelError {
    #[error("label mask {width}x{height} needs {expected} bytes, got {got}")]
    WrongSize { width: u32, height: u32, expected: usize, got: usize },
    #[error("label value {value} at pixel {index} is not 0 (background), 1 (foreground) or 255 (ignore)")]
    BadValue { value: u8, index: usize },
    #[error("label PNG could not be decoded: {0}")]
    Png(#[from] image::ImageError),
}

impl LabelMask {
    /// What the floorplan has: floor, walls, ceiling, pillars.
    pub const BACKGROUND: u8 = 0;
    /// What the floorplan lacks: clutter, people, unplanned structure.
    pub const FOREGROUND: u8 = 1;
    /// No label: the pixel takes no part in training or evaluation.
    pub const IGNORE: u8 = 255;

    pub fn filled(width: u32, height: u32, label: u8) -> Self {
        debug_assert!(Self::is_valid_label(label));
        LabelMask { width, height, labels: vec![label; width as usize * height as usize] }
    }

    pub fn from_raw(width: u32, height: u32, labels: Vec<u8>) -> Result<Self, LabelError> {
        let expected = width as usize * height as usize;
        if labels.len() != expected {
            return Err(LabelError::WrongSize { width, height, expected, got: labels.len() });
        }
        if let Some(index) = labels.iter().position(|v| !Self::is_valid_label(*v)) {
            return Err(LabelError::BadValue { value: labels[index], index });
        }
        Ok(LabelMask { width, height, labels })
    }

    pub fn is_valid_label(value: u8) -> bool {
        matches!(value, Self::BACKGROUND | Self::FOREGROUND | Self::IGNORE)
    }

    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
    pub fn labels(&self) -> &[u8] {
        &self.labels
    }

    pub fn get(&self, col: u32, row: u32) -> u8 {
        self.labels[row as usize * self.width as usize + col as usize]
    }

    pub fn set(&mut self, col: u32, row: u32, label: u8) {
        debug_assert!(Self::is_valid_label(label));
        self.labels[row as usize * self.width as usize + col as usize] = label;
    }

    /// Share of pixels that carry a label (not [`LabelMask::IGNORE`]).
    pub fn labelled_fraction(&self) -> f64 {
        let labelled = self.labels.iter().filter(|v| **v != Self::IGNORE).count();
        labelled as f64 / self.labels.len().max(1) as f64
    }

    /// An 8-bit grayscale PNG whose pixel values are the labels.
    pub fn to_png(&self) -> Vec<u8> {
        let image = GrayImage::from_raw(self.width, self.height, self.labels.clone())
            .expect("invariant: labels hold width*height bytes");
        let mut png = Vec::new();
        image
            .write_to(&mut Cursor::new(&mut png), ImageFormat::Png)
            .expect("invariant: encoding a gray image into memory cannot fail");
        png
    }

    /// Reads a label PNG (8-bit grayscale) and checks every value.
    pub fn from_png(png: &[u8]) -> Result<Self, LabelError> {
        let image = image::load_from_memory_with_format(png, ImageFormat::Png)?.into_luma8();
        let (width, height) = image.dimensions();
        Self::from_raw(width, height, image.into_raw())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_keeps_every_label() {
        let labels: Vec<u8> = (0..12 * 7).map(|i| [0u8, 1, 255][i % 3]).collect();
        let mask = LabelMask::from_raw(12, 7, labels).unwrap();
        let back = LabelMask::from_png(&mask.to_png()).unwrap();
        assert_eq!(back, mask);
        assert!((mask.labelled_fraction() - 2.0 / 3.0).abs() < 1e-9);
    }

    #[test]
    fn values_other_than_0_1_255_are_refused() {
        let err = LabelMask::from_raw(2, 1, vec![0, 7]).unwrap_err();
        assert!(matches!(err, LabelError::BadValue { value: 7, index: 1 }));
        assert!(matches!(LabelMask::from_raw(2, 2, vec![0; 3]), Err(LabelError::WrongSize { .. })));
        assert!(LabelMask::from_png(b"not a png").is_err());
    }
}
