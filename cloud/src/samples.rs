//! Stored frames as training samples: PNGs decoded and resized to the network's input size.

use planloc_model::Sample;
use planloc_protocol::{LabelMask, PseudolabelFrame};

use crate::store::FrameKey;

#[derive(Debug, thiserror::Error)]
pub enum SampleError {
    #[error("frame {key}: RGB PNG does not decode: {source}")]
    Rgb {
        key: FrameKey,
        #[source]
        source: image::ImageError,
    },
    #[error("frame {key}: label PNG does not decode: {source}")]
    Labels {
        key: FrameKey,
        #[source]
        source: planloc_protocol::LabelError,
    },
    #[error("frame {key}: image is {rgb_w}x{rgb_h} but labels are {label_w}x{label_h}")]
    SizeMismatch { key: FrameKey, rgb_w: u32, rgb_h: u32, label_w: u32, label_h: u32 },
    #[error("frame {key}: {source}")]
    Resize {
        key: FrameKey,
        #[source]
        source: planloc_model::ModelError,
    },
}

/// A frame's image and labels, decoded (sizes bounded) and checked to be the same size: the
/// cloud checks every frame so before it stores it.
pub fn decode_frame_images(frame: &PseudolabelFrame) -> Result<(image::RgbImage, LabelMask), SampleError> {
    let key = || FrameKey::of(frame);
    let rgb = planloc_protocol::load_png(&frame.rgb_png)
        .map_err(|source| SampleError::Rgb { key: key(), source })?
        .into_rgb8();
    let labels = LabelMask::from_png(&frame.label_png).map_err(|source| SampleError::Labels { key: key(), source })?;
    let (w, h) = rgb.dimensions();
    if (labels.width(), labels.height()) != (w, h) {
        return Err(SampleError::SizeMismatch {
            key: key(),
            rgb_w: w,
            rgb_h: h,
            label_w: labels.width(),
            label_h: labels.height(),
        });
    }
    Ok((rgb, labels))
}

/// Decodes a frame's image and labels and resizes both to `height` x `width` (bilinear for the
/// image, nearest for the labels, so no label is ever blended).
pub fn frame_to_sample(frame: &PseudolabelFrame, height: usize, width: usize) -> Result<Sample, SampleError> {
    let key = || FrameKey::of(frame);
    let (rgb, labels) = decode_frame_images(frame)?;
    let (w, h) = rgb.dimensions();
    let resize = |source| SampleError::Resize { key: key(), source };
    let rgb =
        planloc_model::resize_rgb_bilinear(rgb.as_raw(), h as usize, w as usize, height, width).map_err(resize)?;
    let labels = planloc_model::resize_labels_nearest(labels.labels(), h as usize, w as usize, height, width)
        .map_err(|source| SampleError::Resize { key: key(), source })?;
    Ok(Sample { rgb, labels, height, width })
}

/// The frames of one task in memory, under a name for reports and metric keys (a floorplan ID,
/// or `source` for the pretraining set).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TaskSamples {
    pub name: String,
    pub samples: Vec<Sample>,
}

impl TaskSamples {
    pub fn new(name: impl Into<String>, samples: Vec<Sample>) -> Self {
        TaskSamples { name: name.into(), samples }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::image_frame;
    use planloc_protocol::FloorplanId;

    #[test]
    fn a_frame_becomes_a_sample_of_the_network_size_with_its_labels() {
        let frame = image_frame("r1", 1, &FloorplanId::from_mesh_bytes(b"a"), 48, 40, 3);
        let sample = frame_to_sample(&frame, 32, 32).unwrap();
        assert_eq!((sample.height, sample.width, sample.rgb.len()), (32, 32, 32 * 32 * 3));
        assert!(sample.labels.iter().all(|&l| LabelMask::is_valid_label(l)));
        assert!(sample.labels.contains(&1) && sample.labels.contains(&0));
    }

    #[test]
    fn a_frame_whose_labels_do_not_match_its_image_is_refused() {
        let mut frame = image_frame("r1", 1, &FloorplanId::from_mesh_bytes(b"a"), 48, 40, 3);
        frame.label_png = LabelMask::filled(10, 10, 0).to_png();
        assert!(matches!(frame_to_sample(&frame, 32, 32), Err(SampleError::SizeMismatch { .. })));
        frame.rgb_png = b"not a png".to_vec();
        assert!(matches!(frame_to_sample(&frame, 32, 32), Err(SampleError::Rgb { .. })));
    }
}
