//! The robot's segmentation network: camera images to background/foreground masks, at the
//! network's input size, whatever size the cameras have.

use crate::sensors::CameraImage;
use planloc_model::{FastScnn, ModelError, cpu_device, read_manifest, resize_labels_nearest, resize_rgb_bilinear};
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
    /// through the network as one batch at its input size and the labels are resized back.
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
        let inputs = present
            .iter()
            .map(|image| resize_rgb_bilinear(&image.rgb, image.height as usize, image.width as usize, h, w))
            .collect::<Result<Vec<_>, _>>()?;
        let mut masks = planloc_model::segment(&self.model, &inputs, h, w)?.into_iter();
        images
            .iter()
            .map(|image| match image {
                None => Ok(None),
                Some(image) => {
                    let mask = masks.next().expect("invariant: one mask per present image");
                    resize_labels_nearest(&mask, h, w, image.height as usize, image.width as usize).map(Some)
                }
            })
            .collect()
    }
}
