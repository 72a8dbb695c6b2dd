mod common;
use planloc_model::*;
#[test]
fn scratch() {
    let frames = common::synthetic_frames(4, 64, 64);
    let fg: usize = frames.iter().map(|f| f.labels.iter().filter(|&&l| l == 1).count()).sum();
    println!("foreground share {:.3}", fg as f64 / (4.0 * 64.0 * 64.0));
    for lr in [2e-3, 5e-3, 1e-2] {
        let device = cpu_device();
        let mut model = FastScnnConfig::new().with_seed(1).init(&device).train();
        let batch = make_batch(&frames, None, &device).unwrap();
        let mut opt = adam();
        let t = std::time::Instant::now();
        for step in 1..=100 {
            let (m, o) = train_step(model, &mut opt, &batch, lr, &no_extra_loss);
            model = m;
            if step % 10 == 0 {
                let e = evaluate(&model, &frames, 4).unwrap();
                println!("lr {lr} step {step} loss {:.4} miou {:.4} ({:.1}s)", o.cross_entropy, e.iou.miou().unwrap(), t.elapsed().as_secs_f64());
            }
        }
    }
}
