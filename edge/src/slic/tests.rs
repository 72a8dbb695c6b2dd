use super::isa::Isa;
use super::*;

/// A splitmix64 stream, so test images need no random-number crate.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Roughly normal, standard deviation 1 (sum of four uniforms).
    fn normal(&mut self) -> f64 {
        let u: f64 = (0..4).map(|_| (self.next() >> 11) as f64 / (1u64 << 53) as f64).sum();
        (u - 2.0) * 3f64.sqrt()
    }
}

/// Four flat rectangles meeting off the seed grid and a disc across three of them, with the
/// region of each pixel (0..=3 the rectangles, 4 the disc). `noise` is a standard deviation in
/// 8-bit levels.
fn shapes(width: usize, height: usize, noise: f64) -> (Vec<u8>, Vec<u32>) {
    const COLOURS: [[f64; 3]; 5] =
        [[200.0, 40.0, 40.0], [40.0, 160.0, 60.0], [50.0, 60.0, 200.0], [230.0, 210.0, 60.0], [120.0, 30.0, 140.0]];
    let (split_x, split_y) = (width * 9 / 20, height * 11 / 25);
    let (cx, cy, r) = (width as f64 * 0.6, height as f64 * 0.55, height as f64 * 0.22);
    let mut rng = Noise(7);
    let mut rgb = Vec::with_capacity(width * height * 3);
    let mut regions = Vec::with_capacity(width * height);
    for y in 0..height {
        for x in 0..width {
            let in_disc = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2) <= r * r;
            let region = if in_disc { 4 } else { u32::from(x >= split_x) + 2 * u32::from(y >= split_y) };
            regions.push(region);
            for c in COLOURS[region as usize] {
                rgb.push((c + noise * rng.normal()).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    (rgb, regions)
}

/// Something like a photograph: smooth shading, a few objects, mild sensor noise (skimage's slic,
/// like ours, breaks up into a few big pieces on this low-contrast scene from a noise of about 6
/// levels up: pixel noise then outweighs the shading and the connectivity step merges the
/// fragments).
fn photo_like(width: usize, height: usize) -> Vec<u8> {
    let mut rng = Noise(11);
    let mut rgb = Vec::with_capacity(width * height * 3);
    for y in 0..height {
        for x in 0..width {
            let (u, v) = (x as f64 / width as f64, y as f64 / height as f64);
            let mut c = [90.0 + 80.0 * u, 110.0 + 60.0 * v, 130.0 - 50.0 * u * v];
            if (u - 0.3).powi(2) + (v - 0.4).powi(2) < 0.02 {
                c = [200.0, 180.0 - 60.0 * v, 90.0];
            }
            if (0.55..0.8).contains(&u) && (0.5..0.9).contains(&v) {
                c = [60.0 + 40.0 * (12.0 * u).sin(), 70.0, 60.0];
            }
            for ch in c {
                rgb.push((ch + 3.0 * rng.normal()).round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    rgb
}

/// How many 4-connected pieces each label has.
fn pieces_per_label(sp: &Superpixels) -> Vec<usize> {
    let (w, h) = (sp.width, sp.height);
    let mut seen = vec![false; w * h];
    let mut pieces = vec![0; sp.count];
    let mut stack = Vec::new();
    for start in 0..w * h {
        if seen[start] {
            continue;
        }
        let label = sp.labels[start];
        pieces[label as usize] += 1;
        seen[start] = true;
        stack.push(start);
        while let Some(p) = stack.pop() {
            let (y, x) = (p / w, p % w);
            let next = [
                (x + 1 < w).then(|| p + 1),
                (x > 0).then(|| p - 1),
                (y + 1 < h).then(|| p + w),
                (y > 0).then(|| p - w),
            ];
            for q in next.into_iter().flatten() {
                if !seen[q] && sp.labels[q] == label {
                    seen[q] = true;
                    stack.push(q);
                }
            }
        }
    }
    pieces
}

fn assert_well_formed(sp: &Superpixels) {
    assert_eq!(sp.labels.len(), sp.width * sp.height);
    assert!(sp.count >= 1);
    assert!(sp.labels.iter().all(|&l| (l as usize) < sp.count), "labels within 0..{}", sp.count);
    let pieces = pieces_per_label(sp);
    assert!(pieces.iter().all(|&p| p == 1), "every label used, each one 4-connected region: {pieces:?}");
}

#[test]
fn superpixels_recover_the_boundaries_of_flat_colour_regions() {
    let (w, h) = (160, 120);
    let (rgb, regions) = shapes(w, h, 0.0);
    let sp = slic(&rgb, w, h, &SlicParams::default()).unwrap();
    assert_well_formed(&sp);
    let recall = boundary_recall(&sp.labels, &regions, w, h, 1);
    let ue = undersegmentation_error(&sp.labels, &regions, w, h);
    assert!(recall >= 0.95, "boundary recall {recall}");
    assert!(ue <= 0.02, "undersegmentation error {ue}");
    // Superpixels keep to one region: at most 1% of them have more than 2% of their pixels outside
    // their main region, and none more than 10% (skimage's slic has one at 8.5% on this image, a
    // sliver merged across an edge by the connectivity step).
    let mut per_region = vec![[0usize; 5]; sp.count];
    for (&l, &r) in sp.labels.iter().zip(&regions) {
        per_region[l as usize][r as usize] += 1;
    }
    let outside: Vec<f64> = per_region
        .iter()
        .map(|counts| 1.0 - *counts.iter().max().unwrap() as f64 / counts.iter().sum::<usize>() as f64)
        .collect();
    let straddling = outside.iter().filter(|&&o| o > 0.02).count();
    let worst = outside.iter().cloned().fold(0.0, f64::max);
    assert!(straddling * 100 <= sp.count, "{straddling} of {} superpixels straddle two regions", sp.count);
    assert!(worst <= 0.10, "a superpixel has {:.1}% outside its main region", 100.0 * worst);
}

#[test]
fn superpixels_recover_noisy_region_boundaries() {
    let (w, h) = (640, 480);
    let (rgb, regions) = shapes(w, h, 8.0);
    let sp = slic(&rgb, w, h, &SlicParams::default()).unwrap();
    assert_well_formed(&sp);
    let recall = boundary_recall(&sp.labels, &regions, w, h, 2);
    let ue = undersegmentation_error(&sp.labels, &regions, w, h);
    assert!(recall >= 0.95, "boundary recall {recall}");
    assert!(ue <= 0.03, "undersegmentation error {ue}");
}

#[test]
fn every_superpixel_is_one_4_connected_region_labelled_from_0() {
    let (w, h) = (320, 240);
    let sp = slic(&photo_like(w, h), w, h, &SlicParams::default()).unwrap();
    assert_well_formed(&sp);
    // Without the connectivity step labels are only renumbered, and may be in pieces.
    let loose = slic(&photo_like(w, h), w, h, &SlicParams { enforce_connectivity: false, ..SlicParams::default() });
    let loose = loose.unwrap();
    assert!(loose.labels.iter().all(|&l| (l as usize) < loose.count));
    assert!(pieces_per_label(&loose).iter().all(|&p| p >= 1));
}

#[test]
fn a_480x640_image_gets_about_the_400_superpixels_asked_for() {
    let (w, h) = (640, 480);
    let sp = slic(&photo_like(w, h), w, h, &SlicParams::default()).unwrap();
    assert_well_formed(&sp);
    assert!((200..=600).contains(&sp.count), "{} superpixels for 400 asked", sp.count);
    let few = slic(&photo_like(w, h), w, h, &SlicParams { superpixels: 50, ..SlicParams::default() }).unwrap();
    assert!((25..=75).contains(&few.count), "{} superpixels for 50 asked", few.count);
}

#[test]
fn the_same_image_gives_the_same_labels_on_any_number_of_threads() {
    let (w, h) = (320, 240);
    let rgb = photo_like(w, h);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| slic(&rgb, w, h, &SlicParams::default()).unwrap())
    };
    let one = run(1);
    assert_eq!(one, run(1));
    assert_eq!(one, run(2));
    assert_eq!(one, run(3));
}

#[test]
fn the_vector_builds_and_the_baseline_build_give_identical_labels() {
    let (w, h) = (200, 150);
    let rgb = photo_like(w, h);
    let baseline = slic_with(Isa::Baseline, &rgb, w, h, &SlicParams::default()).unwrap();
    for isa in Isa::available() {
        assert_eq!(baseline, slic_with(isa, &rgb, w, h, &SlicParams::default()).unwrap(), "{isa:?}");
    }
}

#[test]
fn tiny_images_get_superpixels_too() {
    for (w, h) in [(1, 1), (4, 4), (7, 1), (1, 7), (3, 2), (16, 9)] {
        let rgb = photo_like(w, h);
        for superpixels in [1, 3, 400] {
            let params = SlicParams { superpixels, ..SlicParams::default() };
            let sp = slic(&rgb, w, h, &params).unwrap_or_else(|e| panic!("{w}x{h}, {superpixels}: {e}"));
            assert_well_formed(&sp);
            assert!(sp.count <= (w * h).min(superpixels.max(1) * 3), "{w}x{h}, {superpixels}: {}", sp.count);
        }
    }
    // A flat image is still labelled.
    let sp = slic(&[9u8; 3 * 16], 4, 4, &SlicParams::default()).unwrap();
    assert_well_formed(&sp);
}

#[test]
fn bad_input_is_refused_with_a_typed_error() {
    let p = SlicParams::default();
    assert_eq!(slic(&[], 0, 5, &p), Err(SlicError::EmptyImage { width: 0, height: 5 }));
    assert_eq!(slic(&[0; 10], 2, 2, &p), Err(SlicError::BufferLength { len: 10, width: 2, height: 2, expected: 12 }));
    assert!(matches!(slic(&[0; 12], usize::MAX, 2, &p), Err(SlicError::TooLarge { .. })));
    let rgb = [0u8; 12];
    let with = |q: SlicParams| slic(&rgb, 2, 2, &q);
    assert_eq!(with(SlicParams { superpixels: 0, ..p.clone() }), Err(SlicError::ZeroSuperpixels));
    assert_eq!(with(SlicParams { max_iterations: 0, ..p.clone() }), Err(SlicError::ZeroIterations));
    assert_eq!(with(SlicParams { compactness: 0.0, ..p.clone() }), Err(SlicError::Compactness(0.0)));
    assert!(matches!(with(SlicParams { sigma_px: f64::NAN, ..p.clone() }), Err(SlicError::Sigma(_))));
    assert!(matches!(with(SlicParams { min_size_factor: -1.0, ..p.clone() }), Err(SlicError::SizeFactors { .. })));
}

/// A 40x30 test card: gradients, a red square, a green disc.
fn test_card() -> Vec<u8> {
    let (w, h) = (40usize, 30usize);
    let mut rgb = Vec::with_capacity(w * h * 3);
    for y in 0..h {
        for x in 0..w {
            let mut c = [(x * 6 + y * 2) % 256, (y * 8 + x / 10 * 40) % 256, (x * y / 3 + 30) % 256];
            if (22..34).contains(&x) && (5..17).contains(&y) {
                c = [230, 40, 40];
            }
            if (x as i64 - 10).pow(2) + (y as i64 - 20).pow(2) <= 36 {
                c = [20, 200, 90];
            }
            rgb.extend(c.map(|v| v as u8));
        }
    }
    rgb
}

#[test]
fn a_small_image_gets_exactly_skimages_superpixels() {
    // skimage 0.26: slic(card, n_segments=12, compactness=10, sigma=0.2, start_label=0), labels in
    // base 36 (`ops/bench/README.md` has the script that made it).
    #[rustfmt::skip]
    let want: [&str; 30] = [
        "0000000000000111111111112222222222222222",
        "0000000000001111111111112222222222222222",
        "0000000000111111111111111222222222222222",
        "0000000000111111111111111222222222222222",
        "0000000000111111111111111222222222222222",
        "0000000000111111111111333333333333222222",
        "0000000000411111111111333333333333222222",
        "4400000000444111111111333333333333222222",
        "4444400000444411111111333333333333333222",
        "4444444444444441111115333333333333333333",
        "4444444444444444111155333333333333333333",
        "4444444444444444411155333333333333333333",
        "4444444444444444441155333333333333333333",
        "4444444444444444444155333333333333333333",
        "4444444444644444455555333333333333333333",
        "4444444666666655555555333333333333333333",
        "4444446666666665555555333333333333333333",
        "6644466666666666555555555555557777777777",
        "6666466666666666555555555555557777777788",
        "6666666666666666555555555555557777777888",
        "6666666666666666655555555555557777998888",
        "6666666666666666555555555555557779998888",
        "6666666666666666555577777777777999998888",
        "6666666666666666555577777777779999988888",
        "6666666666666665555577777777799999988888",
        "6666666666666665555577777777999999988888",
        "6666666666666665555577777779999999888888",
        "6666666666777777777777777799999999888888",
        "6666666666777777777777777999999999888888",
        "6666666666777777777777779999999998888888",
    ];
    let want: Vec<u32> = want.iter().flat_map(|row| row.chars().map(|c| c.to_digit(36).unwrap())).collect();
    let params = SlicParams { superpixels: 12, ..SlicParams::default() };
    let sp = slic(&test_card(), 40, 30, &params).unwrap();
    assert_eq!(sp.count, 10);
    assert_eq!(sp.labels, want);
}
