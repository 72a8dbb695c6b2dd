//! Image files in: RGB, 8-bit grey and 8/16-bit class-index images, with errors naming the file.

use std::path::Path;

use image::{DynamicImage, ImageReader};

use crate::DataError;

fn decode(path: &Path) -> Result<DynamicImage, DataError> {
    let problem = |problem: String| DataError::Image { path: path.to_path_buf(), problem };
    let reader =
        ImageReader::open(path).map_err(|source| DataError::Io { path: path.to_path_buf(), action: "open", source })?;
    let reader = reader.with_guessed_format().map_err(|e| problem(format!("reading the header: {e}")))?;
    reader.decode().map_err(|e| problem(format!("does not decode ({e}); the file is broken or not an image")))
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
