use super::*;
use crate::slic::Superpixels;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use planloc_mesh::TriangleMesh;
use planloc_protocol::PinholeCamera;

const DEG: f64 = std::f64::consts::PI / 180.0;

/// An axis-aligned box (its six faces).
fn cuboid(min: [f64; 3], max: [f64; 3]) -> TriangleMesh {
    let v: Vec<Point3<f64>> = (0..8)
        .map(|i| {
            let pick = |bit: usize, axis: usize| if i & bit == 0 { min[axis] } else { max[axis] };
            Point3::new(pick(1, 0), pick(2, 1), pick(4, 2))
        })
        .collect();
    let faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]];
    let triangles = faces.iter().flat_map(|[a, b, c, d]| [[*a, *b, *c], [*a, *c, *d]]).collect();
    TriangleMesh::new(v, triangles).unwrap()
}

/// A 16-ring scan from the origin: elevations -15..15 degrees, `steps` azimuths.
fn scan(scene: &MeshIndex, steps: usize) -> Vec<Point3<f64>> {
    let mut points = Vec::new();
    for step in 0..steps {
        let azimuth = std::f64::consts::TAU * step as f64 / steps as f64;
        for ring in 0..16 {
            let elevation = (-15.0 + 2.0 * ring as f64) * DEG;
            let d = Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
            if let Some(hit) = scene.cast_ray(&Point3::origin(), &d, 100.0) {
                points.push(Point3::from(d * hit.distance_m));
            }
        }
    }
    points
}

/// A camera looking along the LiDAR's +x axis, its centre at `offset` in the LiDAR frame.
fn forward_camera(width: u32, height: u32, offset: [f64; 3]) -> CameraCalibration {
    let optical = UnitQuaternion::from_basis_unchecked(&[-Vector3::y(), -Vector3::z(), Vector3::x()]);
    CameraCalibration {
        name: "cam0".into(),
        camera: PinholeCamera::from_horizontal_fov(width, height, 90.0 * DEG),
        lidar_from_camera: Isometry3::from_parts(Translation3::new(offset[0], offset[1], offset[2]), optical),
    }
}

fn resolution_16x1024() -> LidarResolution {
    LidarResolution { azimuth_step_rad: std::f64::consts::TAU / 1024.0, elevation_step_rad: 2.0 * DEG }
}

/// A room 12 x 10 x 4 m around the LiDAR (1.5 m above its floor): the plan.
fn room() -> TriangleMesh {
    cuboid([-4.0, -5.0, -1.5], [8.0, 5.0, 2.5])
}

#[test]
fn points_farther_than_delta_from_the_plan_are_foreground() {
    let plan = MeshIndex::new(&room()).unwrap();
    let points = [
        Point3::new(1.0, 0.0, -1.45),    // 5 cm above the floor
        Point3::new(1.0, 0.0, -1.35),    // 15 cm above it
        Point3::new(7.93, 2.0, 0.0),     // 7 cm from the far wall
        Point3::new(f64::NAN, 0.0, 0.0), // broken
    ];
    assert_eq!(label_points_by_distance(&points, &plan, 0.1), vec![0, 1, 0, 255]);
}

#[test]
fn the_lidar_resolution_is_recovered_from_a_scan_with_missing_returns() {
    let room = MeshIndex::new(&room()).unwrap();
    let mut points = scan(&room, 1024);
    // Drop a quarter of the returns (glass, black surfaces).
    let mut k = 0u32;
    points.retain(|_| {
        k = k.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        !(k >> 16).is_multiple_of(4)
    });
    let r = LidarResolution::estimate(&points).unwrap();
    assert!((r.azimuth_step_rad / (std::f64::consts::TAU / 1024.0) - 1.0).abs() < 0.01, "{r:?}");
    assert!((r.elevation_step_rad / (2.0 * DEG) - 1.0).abs() < 0.01, "{r:?}");
    assert!(LidarResolution::estimate(&points[..10]).is_none());
}

/// Images one pixel wide or high are odd but valid: they are labelled, not a crash.
#[test]
fn images_a_pixel_across_project_without_panicking() {
    let room = MeshIndex::new(&room()).unwrap();
    let points = scan(&room, 256);
    for (width, height) in [(1, 1), (1, 48), (64, 1), (2, 2)] {
        let calibration = forward_camera(width, height, [0.0; 3]);
        let projection = project_points(&points, &LidarToCamera::new(&calibration), &resolution_16x1024());
        assert_eq!(projection.fov_mask().len(), (width * height) as usize);
    }
}

#[test]
fn the_fov_mask_is_the_band_between_the_top_and_bottom_rings() {
    let room = MeshIndex::new(&room()).unwrap();
    let points = scan(&room, 1024);
    let calibration = forward_camera(128, 96, [0.0; 3]);
    let projector = LidarToCamera::new(&calibration);
    let projection = project_points(&points, &projector, &resolution_16x1024());
    let fov = projection.fov_mask();
    let lidar_from_camera = calibration.lidar_from_camera;
    let (mut inside, mut outside) = (0, 0);
    for row in 0..96 {
        for col in 0..128 {
            let d_lidar = lidar_from_camera.rotation * calibration.camera.ray(col as f64, row as f64);
            let elevation = d_lidar.z.atan2(d_lidar.xy().norm()) / DEG;
            let value = fov[row * 128 + col];
            if elevation.abs() <= 15.0 {
                assert_eq!(value, 255, "pixel ({col}, {row}) at {elevation:.1} deg is inside the LiDAR's reach");
                inside += 1;
            } else if elevation.abs() >= 15.0 + 2.0 {
                assert_eq!(value, 0, "pixel ({col}, {row}) at {elevation:.1} deg is beyond the outer ring");
                outside += 1;
            }
        }
    }
    assert!(inside > 2000 && outside > 2000, "{inside} inside, {outside} outside");
}

/// Superpixels from a label image.
fn superpixels(width: usize, height: usize, labels: Vec<u32>) -> Superpixels {
    let count = *labels.iter().max().unwrap() as usize + 1;
    Superpixels { width, height, labels, count }
}

#[test]
fn a_point_hidden_behind_a_nearer_surface_does_not_vote() {
    // A panel 2 m ahead covers the view; one far return (6 m, foreground) lies between four of
    // the panel's returns, half a step off in azimuth and elevation.
    let resolution = resolution_16x1024();
    let (da, de) = (resolution.azimuth_step_rad, resolution.elevation_step_rad);
    let at = |range: f64, azimuth: f64, elevation: f64| {
        Point3::new(
            range * elevation.cos() * azimuth.cos(),
            range * elevation.cos() * azimuth.sin(),
            range * elevation.sin(),
        )
    };
    let mut points: Vec<Point3<f64>> = Vec::new();
    for i in -40..=40 {
        for j in -5..=5 {
            points.push(at(2.0 / (i as f64 * da).cos() / (j as f64 * de).cos(), i as f64 * da, j as f64 * de));
        }
    }
    let far = points.len();
    points.push(at(6.0, 0.5 * da, 0.5 * de));
    let mut point_labels = vec![LabelMask::BACKGROUND; points.len()];
    point_labels[far] = LabelMask::FOREGROUND;

    let calibration = forward_camera(640, 480, [0.0; 3]);
    let projector = LidarToCamera::new(&calibration);
    let (w, h) = (640usize, 480usize);
    // The far point's own pixel is a superpixel of its own; everything else is another.
    let ([u, v], _) = projector.project(&points[far]).unwrap();
    let far_pixel = (v + 0.5).floor() as usize * w + (u + 0.5).floor() as usize;
    let mut labels = vec![0u32; w * h];
    labels[far_pixel] = 1;
    let sp = superpixels(w, h, labels);
    // It lands in a gap: no panel return shares its pixel, so a one-pixel z-buffer would let it vote.
    for p in &points[..far] {
        let ([pu, pv], _) = projector.project(p).unwrap();
        assert_ne!((pv + 0.5).floor() as usize * w + (pu + 0.5).floor() as usize, far_pixel);
    }

    let projection = project_points(&points, &projector, &resolution);
    assert_eq!(projection.hidden, 1);
    assert!(projection.visible.iter().all(|p| p.point as usize != far));
    let (mask, counts) = vote_superpixels(&sp, &projection.visible, &point_labels, 0.5);
    assert_eq!(mask.labels()[far_pixel], LabelMask::IGNORE);
    assert_eq!(counts.without_points, 1);

    // Without the panel it votes.
    let alone = project_points(&points[far..], &projector, &resolution);
    let (mask, _) = vote_superpixels(&sp, &alone.visible, &point_labels[far..], 0.5);
    assert_eq!(mask.labels()[far_pixel], LabelMask::FOREGROUND);
}

#[test]
fn no_point_behind_what_the_camera_itself_sees_votes() {
    // The camera sits 0.3 m below the LiDAR; a crate 2 m ahead hides part of the far wall from
    // the camera that the LiDAR, higher up, sees over the crate.
    let mut scene = room();
    scene.append(&cuboid([2.0, -0.6, -1.5], [2.6, 0.6, -0.2]));
    let scene = MeshIndex::new(&scene).unwrap();
    let points = scan(&scene, 1024);
    let calibration = forward_camera(640, 480, [0.0, 0.0, -0.3]);
    let projector = LidarToCamera::new(&calibration);
    let projection = project_points(&points, &projector, &resolution_16x1024());
    let camera_centre = Point3::from(calibration.lidar_from_camera.translation.vector);
    // How far the point lies behind the first surface the camera sees in its direction.
    let behind_m = |p: &Point3<f64>| {
        let d = p - camera_centre;
        scene.cast_ray(&camera_centre, &d, 100.0).map_or(0.0, |hit| d.norm() - hit.distance_m)
    };
    let margin_m = |p: &Point3<f64>| HIDDEN_MARGIN_M + HIDDEN_MARGIN_RELATIVE * (p - camera_centre).norm();
    let occluded = points.iter().filter(|p| projector.pixel_of(p).is_some() && behind_m(p) > margin_m(p)).count();
    assert!(occluded >= 50, "the scene must hide returns from the camera: {occluded}");
    // Returns on the crate's top, which the camera sees edge-on, are within the margin and may vote.
    let leaked =
        projection.visible.iter().filter(|v| behind_m(&points[v.point as usize]) > margin_m(&points[v.point as usize]));
    assert_eq!(leaked.count(), 0, "of {occluded} occluded returns");
    // And the z-buffer hides little else: at most as many again as are truly occluded.
    assert!(projection.hidden <= 2 * occluded, "{} hidden, {occluded} occluded", projection.hidden);
}

#[test]
fn a_superpixel_with_spread_out_depths_is_ignored() {
    // Three superpixels side by side: one with voters at 2.0 and 2.2 m, one at 2 and 4 m (a depth
    // edge), one with no voter.
    let (w, h) = (30usize, 10usize);
    let labels: Vec<u32> = (0..w * h).map(|i| ((i % w) / 10) as u32).collect();
    let sp = superpixels(w, h, labels);
    let point = |point: u32, col: u32, range_m: f32| ImagePoint { point, pixel: 5 * w as u32 + col, range_m };
    let visible = [point(0, 2, 2.0), point(1, 7, 2.2), point(2, 12, 2.0), point(3, 17, 4.0)];
    let point_labels = [LabelMask::FOREGROUND; 4];
    let (mask, counts) = vote_superpixels(&sp, &visible, &point_labels, 0.5);
    assert_eq!(mask.get(0, 0), LabelMask::FOREGROUND);
    assert_eq!(mask.get(15, 0), LabelMask::IGNORE, "spread of 1 m > 0.5 m");
    assert_eq!(mask.get(25, 0), LabelMask::IGNORE, "no point");
    assert_eq!(counts, VoteCounts { superpixels: 3, labelled: 1, without_points: 1, spread_out: 1, tied: 0 });
    // With the office's 1 m limit the depth edge is labelled.
    let (mask, _) = vote_superpixels(&sp, &visible, &point_labels, 1.0);
    assert_eq!(mask.get(15, 0), LabelMask::FOREGROUND);
}

#[test]
fn the_majority_of_the_voters_labels_a_superpixel_and_a_tie_is_ignored() {
    let (w, h) = (20usize, 4usize);
    let sp = superpixels(w, h, (0..w * h).map(|i| ((i % w) / 10) as u32).collect());
    let point = |point: u32, col: u32| ImagePoint { point, pixel: col, range_m: 3.0 };
    let visible = [point(0, 1), point(1, 2), point(2, 3), point(3, 11), point(4, 12)];
    let point_labels = [0, 0, 1, 0, 1];
    let (mask, counts) = vote_superpixels(&sp, &visible, &point_labels, 0.5);
    assert_eq!(mask.get(5, 3), LabelMask::BACKGROUND);
    assert_eq!(mask.get(15, 3), LabelMask::IGNORE);
    assert_eq!(counts.tied, 1);
}

/// Renders flat colours by ray casting: the room grey, the crates red, and their labels.
fn render(
    scene: &MeshIndex,
    crates: &MeshIndex,
    calibration: &CameraCalibration,
    map_from_lidar: &Isometry3<f64>,
) -> (Vec<u8>, Vec<u8>) {
    let map_from_camera = map_from_lidar * calibration.lidar_from_camera;
    let centre = Point3::from(map_from_camera.translation.vector);
    let (w, h) = (calibration.camera.width, calibration.camera.height);
    let (mut rgb, mut gt) = (Vec::new(), Vec::new());
    for row in 0..h {
        for col in 0..w {
            let d = map_from_camera.rotation * calibration.camera.ray(col as f64, row as f64);
            let hit = scene.cast_ray(&centre, &d, 100.0).unwrap();
            let on_crate = crates.distance_m(&hit.point) < 1e-6;
            rgb.extend_from_slice(if on_crate { &[200, 40, 30] } else { &[120, 120, 130] });
            gt.push(u8::from(on_crate));
        }
    }
    (rgb, gt)
}

#[test]
fn a_frame_labels_unplanned_crates_foreground_and_the_room_background() {
    let mut crates = cuboid([3.0, -1.0, -1.5], [3.8, 0.2, -0.6]);
    crates.append(&cuboid([4.0, 1.0, -1.5], [4.5, 2.0, 0.5]));
    let mut world = room();
    world.append(&crates);
    let (plan, world, crates) =
        (MeshIndex::new(&room()).unwrap(), MeshIndex::new(&world).unwrap(), MeshIndex::new(&crates).unwrap());
    let map_from_lidar = Isometry3::identity();
    let points = scan(&world, 1024);
    let cameras = [forward_camera(160, 120, [0.1, 0.0, -0.12])];
    let (rgb, gt) = render(&world, &crates, &cameras[0], &map_from_lidar);
    let images = [Some(RgbImage { rgb: &rgb, width: 160, height: 120 })];
    let config = PseudolabelConfig::default();
    let resolution = LidarResolution::estimate(&points).unwrap();
    let out = pseudolabel_frame(&plan, &cameras, &images, &points, &map_from_lidar, &resolution, &config).unwrap();
    let labelled = out[0].as_ref().unwrap();
    let mut iou = IouAccumulator::new(2);
    assert!(run::add_agreement(&mut iou, &labelled.labels, &gt));
    let miou = iou.miou().unwrap();
    let (fov, labelled_fov) = labelled.fov_coverage();
    let coverage = labelled_fov as f64 / fov as f64;
    assert!(miou > 0.85, "pseudolabel mIoU {miou:.3} ({:?})", iou.iou());
    assert!(coverage > 0.6, "coverage {coverage:.3} of {fov} field-of-view pixels");

    assert!(matches!(
        pseudolabel_frame(&plan, &cameras, &[], &points, &map_from_lidar, &resolution, &config),
        Err(PseudolabelError::CameraCount { images: 0, cameras: 1 })
    ));
}

use planloc_model::IouAccumulator;
