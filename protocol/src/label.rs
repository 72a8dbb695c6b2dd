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
    #[error("label PNG could not be decoded: {0}")]
    PaletteOrGrey(#[from] png::DecodingError),
    #[error("label PNG is {width}x{height}, over {MAX_IMAGE_SIDE} pixels a side")]
    TooLarge { width: u32, height: u32 },
}

/// What viewers show for the labels of [`LabelMask::to_palette_png`]: background black,
/// foreground white, ignore mid grey (indices 2-254 are never used: magenta).
fn label_palette() -> Vec<u8> {
    let mut palette = [[255, 0, 255]; 256];
    palette[LabelMask::BACKGROUND as usize] = [0, 0, 0];
    palette[LabelMask::FOREGROUND as usize] = [255, 255, 255];
    palette[LabelMask::IGNORE as usize] = [128, 128, 128];
    palette.concat()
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

    /// The same labels as a palette PNG, for files people open: each pixel's index is its label
    /// (what [`LabelMask::from_png`], PIL or numpy read), and viewers show background black,
    /// foreground white and ignore grey, where the grey PNG of [`LabelMask::to_png`] looks black.
    pub fn to_palette_png(&self) -> Vec<u8> {
        let mut png = Vec::new();
        let mut encoder = png::Encoder::new(&mut png, self.width, self.height);
        encoder.set_color(png::ColorType::Indexed);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_palette(label_palette());
        let mut writer = encoder.write_header().expect("invariant: a palette PNG header encodes into memory");
        writer.write_image_data(&self.labels).expect("invariant: labels hold width*height bytes");
        writer.finish().expect("invariant: encoding into memory cannot fail");
        png
    }

    /// Reads a label PNG and checks every value: 8-bit grey ([`LabelMask::to_png`]) or 8-bit
    /// palette ([`LabelMask::to_palette_png`]), whose indices are the labels. Other PNGs are
    /// converted to grey.
    pub fn from_png(png: &[u8]) -> Result<Self, LabelError> {
        if let Some((width, height, labels)) = png_values(png)? {
            return Self::from_raw(width, height, labels);
        }
        let image = load_png(png)?.into_luma8();
        let (width, height) = image.dimensions();
        Self::from_raw(width, height, image.into_raw())
    }
}

/// `(width, height, values)` of an 8-bit grey or palette PNG: the stored bytes, a palette PNG's
/// indices rather than its colours. `None` for any other kind of PNG. Bounded as [`load_png`]:
/// the size is checked before the pixels are allocated.
pub fn png_values(png: &[u8]) -> Result<Option<(u32, u32, Vec<u8>)>, LabelError> {
    let limits = png::Limits { bytes: MAX_IMAGE_BYTES as usize };
    let mut decoder = png::Decoder::new_with_limits(Cursor::new(png), limits);
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info()?;
    let (width, height) = reader.info().size();
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE {
        return Err(LabelError::TooLarge { width, height });
    }
    let one_byte = matches!(
        reader.output_color_type(),
        (png::ColorType::Grayscale | png::ColorType::Indexed, png::BitDepth::Eight)
    );
    if !one_byte {
        return Ok(None);
    }
    let mut values = vec![0; width as usize * height as usize];
    reader.next_frame(&mut values)?;
    Ok(Some((width, height, values)))
}

/// Images on the wire are at most this many pixels a side.
pub const MAX_IMAGE_SIDE: u32 = 8192;
/// The most pixel bytes a decoder may allocate for one image (an 8192 x 8192 RGBA is 256 MiB).
const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// Decodes a PNG from the wire with its size bounded before any pixel is allocated: a few
/// hundred kilobytes of PNG can claim gigabytes of pixels.
pub fn load_png(png: &[u8]) -> image::ImageResult<image::DynamicImage> {
    bounded(image::ImageReader::with_format(Cursor::new(png), ImageFormat::Png)).decode()
}

/// Decodes a camera image, PNG or JPEG as its first bytes say (a bag's `CompressedImage`),
/// with the bounds of [`load_png`]: a JPEG header of a few hundred bytes can claim 16000 x
/// 16000 pixels, which the image crate's default limits let through.
pub fn load_image(bytes: &[u8]) -> image::ImageResult<image::DynamicImage> {
    // This build of the image crate decodes only PNG and JPEG: anything else is `Unsupported`.
    bounded(image::ImageReader::new(Cursor::new(bytes)).with_guessed_format()?).decode()
}

fn bounded<R: std::io::BufRead + std::io::Seek>(mut reader: image::ImageReader<R>) -> image::ImageReader<R> {
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    limits.max_alloc = Some(MAX_IMAGE_BYTES);
    reader.limits(limits);
    reader
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_palette_png_keeps_every_label_and_shows_them_black_white_and_grey() {
        let labels = vec![0, 1, 255, 1, 0, 0];
        let mask = LabelMask::from_raw(3, 2, labels.clone()).unwrap();
        let png = mask.to_palette_png();
        assert_eq!(LabelMask::from_png(&png).unwrap(), mask);
        // What a viewer shows: the image crate expands the palette.
        let shown = load_png(&png).unwrap().into_rgb8();
        let colours: Vec<[u8; 3]> = shown.pixels().map(|p| p.0).collect();
        assert_eq!(colours[..3], [[0, 0, 0], [255, 255, 255], [128, 128, 128]]);
    }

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

    #[test]
    fn a_png_that_claims_a_huge_image_is_refused_before_decoding() {
        // A valid header for 100000 x 100000 pixels (40 GB of RGBA), and no pixel data.
        let mut png = Vec::new();
        png.extend_from_slice(b"\x89PNG\r\n\x1a\n");
        let mut ihdr = Vec::new();
        ihdr.extend_from_slice(b"IHDR");
        ihdr.extend_from_slice(&100_000u32.to_be_bytes());
        ihdr.extend_from_slice(&100_000u32.to_be_bytes());
        ihdr.extend_from_slice(&[8, 6, 0, 0, 0]);
        png.extend_from_slice(&13u32.to_be_bytes());
        png.extend_from_slice(&ihdr);
        png.extend_from_slice(&crc32fast::hash(&ihdr).to_be_bytes());
        let err = load_png(&png).unwrap_err();
        assert!(matches!(err, image::ImageError::Limits(_)), "{err}");
    }

    #[test]
    fn a_jpeg_that_claims_a_huge_image_is_refused_before_decoding() {
        // A 16 x 16 grey JPEG whose frame header (SOF0: length, precision, height, width) is
        // made to claim 16000 x 16000: 256 MB of pixels, under the image crate's default limit
        // of 512 MiB. Through `image::load_from_memory` and `into_rgb8`, as robots decoded bag
        // images before, these 334 bytes took 1.0 GB and 4.1 s.
        let mut jpeg = Vec::new();
        GrayImage::from_pixel(16, 16, image::Luma([90]))
            .write_to(&mut Cursor::new(&mut jpeg), ImageFormat::Jpeg)
            .unwrap();
        assert!(load_image(&jpeg).is_ok());
        let sof = jpeg.windows(2).position(|w| w == [0xff, 0xc0]).unwrap();
        jpeg[sof + 5..sof + 9].copy_from_slice(&[0x3e, 0x80, 0x3e, 0x80]);
        let err = load_image(&jpeg).unwrap_err();
        assert!(matches!(err, image::ImageError::Limits(_)), "{err}");
        assert!(load_image(b"GIF89a, or anything else").is_err());
    }
}
