//! `planloc eval`: score weights on labelled images (mIoU over the whole image and inside the
//! LiDAR field of view).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use planloc_data::{Dataset, class_pixels, constant_predictor_miou};
use planloc_model::{IouAccumulator, RegionEvaluation, cpu_device, evaluate_regions, read_manifest};
use serde_json::json;

use crate::train_cmd::{DataArgs, LabelsArg, dataset_json, parse_size, read_datasets, write_json};

/// Score a model on labelled images: IoU per class and mIoU over the whole image and inside
/// the LiDAR field of view (pseudolabel folders have one; sim bags and NYU folders do not, and
/// count for the whole image only), per dataset and over all.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// The weights (planloc weight file).
    #[arg(long, value_name = "WEIGHTS")]
    model: PathBuf,
    #[command(flatten)]
    data: DataArgs,
    /// Network input HEIGHTxWIDTH, multiples of 32 (default: the size the weights were trained at).
    #[arg(long, value_parser = parse_size)]
    size: Option<(usize, usize)>,
    /// Pseudolabel folders: score against the ground truth or the pseudolabels (auto: ground
    /// truth when every frame has it).
    #[arg(long, value_enum, default_value = "auto")]
    labels: LabelsArg,
    /// Frames per forward pass.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    batch_size: u64,
    /// Write the report (miou_fov, miou_full, iou, per dataset) as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

const CLASSES: [&str; 2] = ["background", "foreground"];

fn iou_json(iou: &IouAccumulator) -> serde_json::Value {
    let per_class = iou.iou();
    let map: serde_json::Map<String, serde_json::Value> =
        CLASSES.iter().zip(per_class).map(|(name, v)| (name.to_string(), json!(v))).collect();
    serde_json::Value::Object(map)
}

/// The figures of one evaluation, for one dataset or all.
fn scores_json(evaluation: &RegionEvaluation, frames: &[&Dataset]) -> serde_json::Value {
    let pixels = class_pixels(frames.iter().flat_map(|d| d.frames.iter()));
    let has_fov = evaluation.fov_frames > 0;
    json!({
        "frames": frames.iter().map(|d| d.frames.len()).sum::<usize>(),
        "miou_full": evaluation.full.miou(),
        "miou_fov": if has_fov { evaluation.fov.miou() } else { None },
        "iou": iou_json(&evaluation.full),
        "iou_fov": if has_fov { iou_json(&evaluation.fov) } else { serde_json::Value::Null },
        "fov_frames": evaluation.fov_frames,
        "loss": evaluation.loss,
        "labelled_pixels": evaluation.labelled_pixels,
        "foreground_share": pixels[1] as f64 / (pixels[0] + pixels[1]).max(1) as f64,
        "constant_predictor_miou": constant_predictor_miou(pixels),
    })
}

fn evaluate_datasets(
    model: &planloc_model::FastScnn,
    datasets: &[&Dataset],
    batch_size: usize,
) -> Result<RegionEvaluation> {
    let samples: Vec<&planloc_model::Sample> = datasets.iter().flat_map(|d| d.samples()).collect();
    let fov: Vec<Option<&[bool]>> = datasets.iter().flat_map(|d| d.frames.iter().map(|f| f.fov.as_deref())).collect();
    Ok(evaluate_regions(model, &samples, &fov, batch_size)?)
}

fn fmt_miou(v: Option<f64>) -> String {
    v.map_or("-".to_string(), |m| format!("{m:.3}"))
}

pub fn run(args: EvalArgs) -> Result<()> {
    let start = Instant::now();
    let bytes = std::fs::read(&args.model).with_context(|| format!("reading --model {}", args.model.display()))?;
    let manifest = read_manifest(&bytes).with_context(|| format!("reading --model {}", args.model.display()))?;
    let model = planloc_model::from_bytes(&bytes, &cpu_device())
        .with_context(|| format!("loading --model {}", args.model.display()))?;
    let size = args.size.unwrap_or((manifest.input_height as usize, manifest.input_width as usize));
    let datasets = read_datasets(&args.data, size, args.labels.into())?;
    let batch_size = args.batch_size as usize;

    let mut per_dataset = Vec::new();
    let mut total = None::<RegionEvaluation>;
    println!("{:<40} {:>7} {:>10} {:>10}", "dataset", "frames", "mIoU full", "mIoU FOV");
    for dataset in &datasets {
        let evaluation = evaluate_datasets(&model, &[dataset], batch_size)
            .with_context(|| format!("evaluating on {}", dataset.path.display()))?;
        let fov = (evaluation.fov_frames > 0).then(|| evaluation.fov.miou()).flatten();
        println!(
            "{:<40} {:>7} {:>10} {:>10}",
            dataset.name,
            dataset.frames.len(),
            fmt_miou(evaluation.full.miou()),
            fmt_miou(fov)
        );
        let mut entry = dataset_json(dataset);
        if let (Some(entry), serde_json::Value::Object(scores)) =
            (entry.as_object_mut(), scores_json(&evaluation, &[dataset]))
        {
            entry.extend(scores);
        }
        per_dataset.push(entry);
        total = Some(match total {
            None => evaluation,
            Some(mut sum) => {
                let pixels = sum.labelled_pixels + evaluation.labelled_pixels;
                sum.loss = (sum.loss * sum.labelled_pixels as f64
                    + evaluation.loss * evaluation.labelled_pixels as f64)
                    / pixels.max(1) as f64;
                sum.labelled_pixels = pixels;
                sum.full.merge(&evaluation.full);
                sum.fov.merge(&evaluation.fov);
                sum.fov_frames += evaluation.fov_frames;
                sum
            }
        });
    }
    let total = total.context("no --data given")?;
    let all: Vec<&Dataset> = datasets.iter().collect();
    let mut report = scores_json(&total, &all);
    if datasets.len() > 1 {
        let fov = (total.fov_frames > 0).then(|| total.fov.miou()).flatten();
        let frames: usize = datasets.iter().map(|d| d.frames.len()).sum();
        println!("{:<40} {:>7} {:>10} {:>10}", "all", frames, fmt_miou(total.full.miou()), fmt_miou(fov));
    }
    if let Some(path) = &args.json {
        if let Some(object) = report.as_object_mut() {
            object.insert("model".into(), json!(args.model));
            object.insert("size".into(), json!([size.0, size.1]));
            object.insert("datasets".into(), json!(per_dataset));
            object.insert("duration_secs".into(), json!(start.elapsed().as_secs_f64()));
        }
        write_json(path, &report)?;
    }
    Ok(())
}
