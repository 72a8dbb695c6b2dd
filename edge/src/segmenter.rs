//! The robot's segmentation network: camera images to background/foreground masks, at the
//! network's input size, whatever size the cameras have.

use crate::sensors::CameraImage;
use planloc_model::{FastScnn, ModelError, cpu_device, read_manifest, resize_rgb_bilinear, segment_to_sizes};
use rayon::prelude::*;
use std::borrow::Cow;
use std::path::Path;

/// A loaded network and the input size it was trained for.
pub struct ModelSegmenter {
    model: FastScnn,
    input_height: usize,
    input_width: usize,
}

impl std::fmt::Debug for ModelSegmenter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ModelSegmenter({}x{})", self.input_height, self.input_width)
    }
}

impl ModelSegmenter {
    /// A network from a weight file's bytes (checked: architecture, hash, size), on the CPU.
    pub fn from_bytes(bytes: &[u8]) -> Result<ModelSegmenter, ModelError> {
        let manifest = read_manifest(bytes)?;
        let model = planloc_model::from_bytes(bytes, &cpu_device())?;
        Ok(ModelSegmenter {
            model,
            input_height: manifest.input_height as usize,
            input_width: manifest.input_width as usize,
        })
    }

    pub fn load(path: &Path) -> Result<ModelSegmenter, ModelError> {
        let bytes =
            std::fs::read(path).map_err(|source| ModelError::Io { path: path.into(), action: "read", source })?;
        ModelSegmenter::from_bytes(&bytes)
    }

    /// A network in memory, run at `input_height` x `input_width` (multiples of 32).
    pub fn new(model: FastScnn, input_height: usize, input_width: usize) -> ModelSegmenter {
        ModelSegmenter { model, input_height, input_width }
    }

    pub fn input_size(&self) -> (usize, usize) {
        (self.input_height, self.input_width)
    }

    /// The same network run at `size` (height, width; multiples of 32) instead, where given:
    /// Fast-SCNN is fully convolutional, so any such size works, and the robot's configuration
    /// (`segmentation.input_height/width`) trades accuracy for time with it.
    pub fn at_input_size(self, size: Option<(usize, usize)>) -> ModelSegmenter {
        match size {
            Some((input_height, input_width)) => ModelSegmenter { input_height, input_width, ..self },
            None => self,
        }
    }

    /// One mask per camera image (`None` stays `None`), at the image's own size: the images run
    /// through the network as one batch at its input size, and its coarse scores are resized
    /// to each image's size ([`segment_to_sizes`]).
    pub fn segment(&self, images: &[Option<CameraImage>]) -> Result<Vec<Option<Vec<u8>>>, ModelError> {
        self.segment_cameras(images, &vec![true; images.len()])
    }

    /// Like [`segment`](Self::segment), for the cameras where `wanted` is true only (the rest
    /// get `None`).
    pub fn segment_cameras(
        &self,
        images: &[Option<CameraImage>],
        wanted: &[bool],
    ) -> Result<Vec<Option<Vec<u8>>>, ModelError> {
        let (h, w) = (self.input_height, self.input_width);
        let images: Vec<Option<&CameraImage>> = images
            .iter()
            .zip(wanted.iter().chain(std::iter::repeat(&true)))
            .map(|(image, &wanted)| image.as_ref().filter(|_| wanted))
            .collect();
        let present: Vec<&CameraImage> = images.iter().flatten().copied().collect();
        if present.is_empty() {
            return Ok(vec![None; images.len()]);
        }
        // The network's input: an image of its own size as it is, others resized (in parallel:
        // three full-size images take ~11 ms on one core).
        let image_sizes: Vec<(usize, usize)> =
            present.iter().map(|image| (image.height as usize, image.width as usize)).collect();
        let inputs = present
            .par_iter()
            .zip(&image_sizes)
            .map(|(image, &(height, width))| {
                if (height, width) == (h, w) {
                    Ok(Cow::Borrowed(image.rgb.as_slice()))
                } else {
                    resize_rgb_bilinear(&image.rgb, height, width, h, w).map(Cow::Owned)
                }
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut masks = segment_to_sizes(&self.model, &inputs, h, w, &image_sizes)?.into_iter();
        Ok(images
            .iter()
            .map(|image| image.map(|_| masks.next().expect("invariant: one mask per present image")))
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use planloc_model::FastScnnConfig;

    fn image(height: u32, width: u32, seed: usize) -> CameraImage {
        let rgb = (0..(height * width * 3) as usize).map(|i| ((i * 31 + seed * 97) % 253) as u8).collect();
        CameraImage { stamp_ns: 0, width, height, rgb, gt_labels: None }
    }

    /// Each camera's mask comes back at its own size, in its own slot; a missing image and a
    /// camera left out stay `None`; an image at the network's size gives the network's labels.
    #[test]
    fn masks_come_back_per_camera_at_each_cameras_size() {
        let model = FastScnnConfig::new().with_seed(3).init(&cpu_device());
        let segmenter = ModelSegmenter::new(model.clone(), 64, 96);
        let images = vec![Some(image(64, 96, 1)), None, Some(image(120, 160, 2)), Some(image(64, 96, 3))];
        let masks = segmenter.segment_cameras(&images, &[true, true, true, false]).unwrap();
        assert_eq!(masks.len(), 4);
        assert_eq!(masks[0].as_ref().map(Vec::len), Some(64 * 96));
        assert!(masks[1].is_none() && masks[3].is_none());
        assert_eq!(masks[2].as_ref().map(Vec::len), Some(120 * 160));
        let own = planloc_model::segment(&model, &[&images[0].as_ref().unwrap().rgb], 64, 96).unwrap();
        assert_eq!(masks[0].as_ref(), own.first());
        assert_eq!(segmenter.segment_cameras(&images, &[false; 4]).unwrap(), vec![None; 4]);
    }
}
