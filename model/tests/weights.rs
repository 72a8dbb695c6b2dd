//! Weight files: a saved model loads back bit for bit; damaged or foreign files are refused
//! with an error naming the file and the fault.

mod common;

use burn::module::{Module, ModuleMapper, Param};
use planloc_model::{
    ARCHITECTURE, FastScnn, FastScnnConfig, ModelError, Tensor, WeightsManifest, cpu_device, from_bytes, load,
    make_batch, read_manifest, save, to_bytes, trainable_parameter_count,
};

fn model() -> FastScnn {
    FastScnnConfig::new().with_seed(11).with_input_height(64).with_input_width(96).init(&cpu_device())
}

fn outputs(model: &FastScnn) -> Vec<f32> {
    let frames = common::synthetic_frames(2, 64, 96);
    let batch = make_batch(&frames, None, &cpu_device()).unwrap();
    common::values(model.forward(batch.images))
}

/// Header length and the manifest, parsed by hand as a reader of the format would.
fn header(bytes: &[u8]) -> (usize, WeightsManifest) {
    let len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    (len, serde_json::from_slice(&bytes[12..12 + len]).unwrap())
}

fn with_header(bytes: &[u8], manifest: &WeightsManifest) -> Vec<u8> {
    let (len, _) = header(bytes);
    let json = serde_json::to_vec(manifest).unwrap();
    let mut out = bytes[..8].to_vec();
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    out.extend_from_slice(&bytes[12 + len..]);
    out
}

#[test]
fn a_saved_model_loads_back_with_bit_identical_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.plnw");
    let original = model();
    save(&original, &path).unwrap();
    let loaded = load(&path, &cpu_device()).unwrap();
    assert_eq!(outputs(&original), outputs(&loaded));
    assert_eq!(trainable_parameter_count(&loaded), trainable_parameter_count(&original));
    assert_eq!(loaded.config().input_height, 64);

    let manifest = read_manifest(&std::fs::read(&path).unwrap()).unwrap();
    assert_eq!(manifest.architecture, ARCHITECTURE);
    assert_eq!((manifest.input_height, manifest.input_width), (64, 96));
    assert_eq!(manifest.parameter_count, 1_775_110);
    assert_eq!(manifest.record_sha256.len(), 64);
    println!("weight file: {} bytes", std::fs::metadata(&path).unwrap().len());
}

#[test]
fn bytes_round_trip_for_the_network() {
    let original = model();
    let bytes = to_bytes(&original).unwrap();
    let loaded = from_bytes(&bytes, &cpu_device()).unwrap();
    assert_eq!(outputs(&original), outputs(&loaded));
}

#[test]
fn a_flipped_byte_in_the_record_is_refused_as_corrupted_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("corrupt.plnw");
    let mut bytes = to_bytes(&model()).unwrap();
    let at = bytes.len() - 1000;
    bytes[at] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let err = load(&path, &cpu_device()).unwrap_err();
    assert!(matches!(err, ModelError::HashMismatch { .. }), "{err}");
    assert!(err.to_string().contains(&path.display().to_string()), "{err}");
}

#[test]
fn a_truncated_file_is_refused_as_truncated() {
    let bytes = to_bytes(&model()).unwrap();
    for len in [0, 5, 10, 40, bytes.len() / 2, bytes.len() - 1] {
        let err = from_bytes(&bytes[..len], &cpu_device()).unwrap_err();
        assert!(matches!(err, ModelError::Truncated { .. }), "{len} bytes: {err}");
    }
    let mut longer = bytes.clone();
    longer.push(0);
    assert!(matches!(from_bytes(&longer, &cpu_device()), Err(ModelError::BadHeader { .. })));
}

#[test]
fn weights_of_another_architecture_are_refused() {
    let bytes = to_bytes(&model()).unwrap();
    let (_, mut manifest) = header(&bytes);
    manifest.architecture = "fast-scnn-bn/1".into();
    let err = from_bytes(&with_header(&bytes, &manifest), &cpu_device()).unwrap_err();
    match &err {
        ModelError::WrongArchitecture { found, expected, .. } => {
            assert_eq!(found, "fast-scnn-bn/1");
            assert_eq!(expected, ARCHITECTURE);
        }
        other => panic!("expected WrongArchitecture, got {other}"),
    }
}

#[test]
fn a_record_for_a_different_shape_is_refused_even_with_a_matching_hash() {
    // The header claims 3 classes, the record holds the 2-class network.
    let bytes = to_bytes(&model()).unwrap();
    let (_, mut manifest) = header(&bytes);
    manifest.config.num_classes = 3;
    let err = from_bytes(&with_header(&bytes, &manifest), &cpu_device()).unwrap_err();
    assert!(matches!(err, ModelError::BadRecord { .. }), "{err}");
}

/// A header that asks for a huge network is refused before anything is allocated (an input of
/// 2^31 - 32 rows took 51.5 GB and aborted the process).
#[test]
fn a_header_asking_for_a_huge_network_is_refused_before_allocating() {
    let bytes = to_bytes(&model()).unwrap();
    let (_, mut manifest) = header(&bytes);
    manifest.input_height = (1 << 31) - 32;
    manifest.config.input_height = (1 << 31) - 32;
    let err = from_bytes(&with_header(&bytes, &manifest), &cpu_device()).unwrap_err();
    assert!(err.to_string().contains("input_height"), "{err}");
    let (_, mut manifest) = header(&bytes);
    manifest.config.max_groups = 1 << 40;
    let err = from_bytes(&with_header(&bytes, &manifest), &cpu_device()).unwrap_err();
    assert!(err.to_string().contains("max_groups"), "{err}");
}

#[test]
fn something_that_is_not_a_weight_file_is_refused() {
    let err = from_bytes(b"PK\x03\x04 a zip file, say, or anything else", &cpu_device()).unwrap_err();
    assert!(matches!(err, ModelError::NotWeights { .. }), "{err}");
    let mut bytes = to_bytes(&model()).unwrap();
    bytes[14] = b'#'; // inside the JSON header
    assert!(matches!(from_bytes(&bytes, &cpu_device()), Err(ModelError::BadHeader { .. })));
}

/// Poisons one parameter with NaN.
struct PoisonFirst(bool);

impl ModuleMapper for PoisonFirst {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if std::mem::replace(&mut self.0, false) { param.map(|t| t.mul_scalar(f32::NAN)) } else { param }
    }
}

#[test]
fn weights_holding_nan_are_refused_naming_the_tensor() {
    let poisoned = model().map(&mut PoisonFirst(true));
    let err = from_bytes(&to_bytes(&poisoned).unwrap(), &cpu_device()).unwrap_err();
    match &err {
        ModelError::NonFinite { tensor, count, .. } => {
            assert!(tensor.contains("downsample"), "{tensor}");
            assert_eq!(*count, 32 * 3 * 3 * 3);
        }
        other => panic!("expected NonFinite, got {other}"),
    }
}
