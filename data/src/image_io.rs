//! Image files in: RGB, 8-bit grey and 8/16-bit class-index images, with errors naming the file.

use std::path::Path;

use image::DynamicImage;

use crate::DataError;

/// An image file holds at most this many bytes (a 8192 x 8192 16-bit PNG stored raw is 128 MiB).
const MAX_IMAGE_FILE_BYTES: u64 = 256 << 20;

/// Decodes a PNG or JPEG file with the bounds robots' images have (at most 8192 pixels a side
/// and 256 MiB decoded, checked from the header before the pixels are allocated).
fn decode(path: &Path) -> Result<DynamicImage, DataError> {
    let problem = |problem: String| DataError::Image { path: path.to_path_buf(), problem };
    let io = |action, source| DataError::Io { path: path.to_path_buf(), action, source };
    let size = std::fs::metadata(path).map_err(|source| io("open", source))?.len();
    if size > MAX_IMAGE_FILE_BYTES {
        return Err(problem(format!("is {size} bytes; an image file holds at most {MAX_IMAGE_FILE_BYTES}")));
    }
    let bytes = std::fs::read(path).map_err(|source| io("read", source))?;
    planloc_protocol::load_image(&bytes)
        .map_err(|e| problem(format!("does not decode ({e}); the file is broken, not a PNG or JPEG, or too large")))
}

/// `(height, width, interleaved RGB8)`; grey and RGBA images are converted.
pub(crate) fn read_rgb(path: &Path) -> Result<(usize, usize, Vec<u8>), DataError> {
    let image = decode(path)?.into_rgb8();
    Ok((image.height() as usize, image.width() as usize, image.into_raw()))
}

/// `(height, width, bytes)` of an 8-bit single-channel image (label and FOV masks): grey, or a
/// palette PNG whose indices are the values (planloc's label files, see
/// `planloc_protocol::LabelMask::to_palette_png`). Anything else is decoded (or explained) by
/// [`decode`].
pub(crate) fn read_gray8(path: &Path) -> Result<(usize, usize, Vec<u8>), DataError> {
    let bytes =
        std::fs::read(path).map_err(|source| DataError::Io { path: path.to_path_buf(), action: "read", source })?;
    if let Ok(Some((width, height, values))) = planloc_protocol::png_values(&bytes) {
        return Ok((height as usize, width as usize, values));
    }
    match decode(path)? {
        DynamicImage::ImageLuma8(image) => Ok((image.height() as usize, image.width() as usize, image.into_raw())),
        other => Err(DataError::Image {
            path: path.to_path_buf(),
            problem: format!("is {:?}, a mask must be 8-bit grey (one channel)", other.color()),
        }),
    }
}

/// `(height, width, class indices)` of an 8- or 16-bit single-channel image.
pub(crate) fn read_class_indices(path: &Path) -> Result<(usize, usize, Vec<u16>), DataError> {
    match decode(path)? {
        DynamicImage::ImageLuma8(image) => {
            Ok((image.height() as usize, image.width() as usize, image.into_raw().into_iter().map(u16::from).collect()))
        }
        DynamicImage::ImageLuma16(image) => Ok((image.height() as usize, image.width() as usize, image.into_raw())),
        other => Err(DataError::Image {
            path: path.to_path_buf(),
            problem: format!("is {:?}, a label image must be 8- or 16-bit grey class indices", other.color()),
        }),
    }
}

/// Checks that a mask has the image's size.
pub(crate) fn same_size(path: &Path, what: &str, mask: (usize, usize), image: (usize, usize)) -> Result<(), DataError> {
    if mask != image {
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            problem: format!("{what} is {}x{}, its image {}x{}", mask.0, mask.1, image.0, image.1),
        });
    }
    Ok(())
}
