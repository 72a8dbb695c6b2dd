//! Point-to-plane ICP of a LiDAR scan against the floorplan's triangles (DESIGN section 5, the
//! paper's appendix "Localisation Parameters").
//!
//! Each scan point is associated with the closest point on the plan (exact, through the plan's
//! closest-point grid or the mesh BVH) and that triangle's normal; the farthest 20 % of
//! associations and those whose scan normal disagrees with the plan's are dropped; a
//! linearised point-to-plane step is solved in 6 or 4 degrees of freedom; repeat until the
//! step is small.

use crate::localise::kdtree::{ChainedQueries, KdTree};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3, Vector6};
use planloc_config::{Dof, IcpConfig};
use planloc_mesh::MeshIndex;
use rayon::prelude::*;
use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// A scan ready for registration: subsampled points with normals, LiDAR frame.
#[derive(Debug, Clone, Default)]
pub struct PreparedScan {
    pub points_lidar: Vec<Point3<f64>>,
    /// Unit normals, oriented towards the sensor; `None` where the neighbourhood is a line (a
    /// 16-beam LiDAR sees the floor as rings far apart): such points skip the normal test.
    pub normals_lidar: Vec<Option<Vector3<f64>>>,
}

/// Why a scan could not be localised.
#[derive(Debug, Clone, PartialEq)]
pub enum IcpFailure {
    TooFewPoints { points: usize, min_points: usize },
    TooFewAssociations { associations: usize },
    NoConvergence { iterations: usize, last_step_m: f64, last_step_rad: f64 },
    PoseJump { translation_m: f64, rotation_rad: f64 },
    Degenerate,
}

impl std::fmt::Display for IcpFailure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IcpFailure::TooFewPoints { points, min_points } => write!(f, "too few points ({points} < {min_points})"),
            IcpFailure::TooFewAssociations { associations } => {
                write!(f, "too few associations with the plan ({associations})")
            }
            IcpFailure::NoConvergence { iterations, last_step_m, last_step_rad } => {
                write!(
                    f,
                    "no convergence after {iterations} iterations (last step {last_step_m:.3} m, {last_step_rad:.4} rad)"
                )
            }
            IcpFailure::PoseJump { translation_m, rotation_rad } => {
                write!(f, "pose jumped {translation_m:.2} m / {rotation_rad:.2} rad from the prediction")
            }
            IcpFailure::Degenerate => write!(f, "the associations do not constrain every degree of freedom"),
        }
    }
}

/// The outcome of registering one scan.
#[derive(Debug, Clone)]
pub struct IcpResult {
    pub map_from_lidar: Isometry3<f64>,
    pub iterations: usize,
    pub converged: bool,
    /// Associations used in the last step.
    pub associations: usize,
    /// RMS point-to-plane distance of those associations, metres.
    pub rms_residual_m: f64,
    /// How well the last step's associations pin the translation.
    pub constraint: Constraint,
    pub failure: Option<IcpFailure>,
}

/// How well a set of associations pins the translation: the eigenvalues of the sum of the
/// plan normals' outer products `n n^T`, ascending. Each counts the associations facing along
/// its eigenvector (by cos^2; they sum to the number of associations): a room gives many in
/// every direction, a corridor's length almost none. Point-to-plane ICP cannot see motion
/// along a direction no normal faces; the position's standard deviation along a direction is
/// about the residual over the square root of its weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Constraint {
    pub weights: [f64; 3],
    /// The unit eigenvector of each weight, map frame: `directions[0]` is the weakest.
    pub directions: [Vector3<f64>; 3],
}

impl Constraint {
    /// No associations: nothing is pinned.
    pub const NONE: Constraint = Constraint {
        weights: [0.0; 3],
        directions: [Vector3::new(1.0, 0.0, 0.0), Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.0, 0.0, 1.0)],
    };

    /// From the eigen decomposition of the sum of `n n^T`.
    fn of(eigen: &nalgebra::SymmetricEigen<f64, nalgebra::U3>) -> Constraint {
        let mut order = [0, 1, 2];
        order.sort_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]));
        Constraint {
            weights: order.map(|i| eigen.eigenvalues[i].max(0.0)),
            directions: order.map(|i| eigen.eigenvectors.column(i).into_owned()),
        }
    }

    /// The horizontal direction (unit, map frame) that the directions weighing less than
    /// `min_weight` leave free, where one lies within 45 degrees of them: ICP holds the
    /// position there at the prediction ([`solve_step`]). Every weak direction counts, not only
    /// the weakest: in a corridor whose floor segmentation dropped, height and the corridor's
    /// length are both free, and the weakest of the two may be the height.
    pub fn weak_horizontal(&self, min_weight: f64) -> Option<[f64; 2]> {
        // The projection onto the free directions; its x-y block's largest eigenvalue is the
        // largest squared share of a horizontal unit vector that lies in them.
        let free: Matrix3<f64> = self
            .weights
            .iter()
            .zip(&self.directions)
            .filter(|(weight, _)| **weight < min_weight)
            .map(|(_, d)| d * d.transpose())
            .sum();
        let horizontal = free.fixed_view::<2, 2>(0, 0).into_owned().symmetric_eigen();
        let k = horizontal.eigenvalues.imax();
        let d = horizontal.eigenvectors.column(k);
        // cos^2 of 45 degrees, less a little for the eigen solver's rounding.
        (horizontal.eigenvalues[k] > 0.49).then(|| [d.x, d.y])
    }
}

/// Voxel edge used to enforce the density limit, metres.
const DENSITY_VOXEL_M: f64 = 0.1;

/// Keeps at most `max_points_per_m3` points per cubic metre, measured in 10 cm voxels (the
/// first points of each voxel in scan order, so the result is deterministic).
pub fn subsample_by_density(points: &[Point3<f64>], max_points_per_m3: f64) -> Vec<Point3<f64>> {
    let per_voxel = (max_points_per_m3 * DENSITY_VOXEL_M.powi(3)).floor().max(1.0) as u32;
    let mut counts: HashMap<(i32, i32, i32), u32, BuildHasherDefault<VoxelHasher>> =
        HashMap::with_capacity_and_hasher(points.len(), Default::default());
    points
        .iter()
        .filter(|p| {
            let key = (
                (p.x / DENSITY_VOXEL_M).floor() as i32,
                (p.y / DENSITY_VOXEL_M).floor() as i32,
                (p.z / DENSITY_VOXEL_M).floor() as i32,
            );
            let count = counts.entry(key).or_insert(0);
            *count += 1;
            *count <= per_voxel
        })
        .copied()
        .collect()
}

/// The Fx hash (rustc's) for voxel keys: the default SipHash resists collision attacks, which a
/// scan cannot mount, at several times the cost.
#[derive(Default)]
struct VoxelHasher(u64);

impl Hasher for VoxelHasher {
    fn write(&mut self, bytes: &[u8]) {
        bytes.iter().for_each(|&b| self.write_u64(u64::from(b)));
    }

    fn write_i32(&mut self, i: i32) {
        self.write_u64(u64::from(i as u32));
    }

    fn write_u64(&mut self, i: u64) {
        self.0 = (self.0.rotate_left(5) ^ i).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }

    fn finish(&self) -> u64 {
        self.0
    }
}

/// Normal of a neighbourhood: its smallest principal axis, if it spreads in two directions.
fn plane_normal(points: &[Point3<f64>], neighbours: &[(f64, u32)]) -> Option<Vector3<f64>> {
    if neighbours.len() < 3 {
        return None;
    }
    let mean =
        neighbours.iter().fold(Vector3::zeros(), |s, (_, i)| s + points[*i as usize].coords) / neighbours.len() as f64;
    let mut covariance = Matrix3::zeros();
    for (_, i) in neighbours {
        let d = points[*i as usize].coords - mean;
        covariance += d * d.transpose();
    }
    let [smallest, middle, largest] = symmetric_eigenvalues(&covariance);
    // Points along one LiDAR ring are a line whose noise would give a random "normal".
    if largest.is_nan() || largest <= 0.0 || middle < 0.1 * largest {
        return None;
    }
    if middle - smallest < 1e-3 * largest {
        // Nearly equal small eigenvalues: the closed form below is ill-conditioned there (and
        // such a blob has no clear normal); the iterative solver is exact, and rare.
        let eigen = covariance.symmetric_eigen();
        let smallest = (0..3).min_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b]))?;
        return Some(eigen.eigenvectors.column(smallest).into_owned());
    }
    // The smallest eigenvalue is simple: `covariance - smallest I` has rank 2 and its null
    // space, the normal, is the cross product of two of its rows (the best conditioned pair).
    let m = covariance - Matrix3::from_diagonal_element(smallest);
    let rows = [m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose()];
    let normal = [rows[0].cross(&rows[1]), rows[0].cross(&rows[2]), rows[1].cross(&rows[2])]
        .into_iter()
        .max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))?;
    Some(normal.normalize())
}

/// Eigenvalues of a symmetric 3x3 matrix, ascending, in closed form (the trigonometric solution
/// of the characteristic cubic, Smith 1961): several times faster than an iterative solver,
/// and normals are estimated for every scan point.
fn symmetric_eigenvalues(a: &Matrix3<f64>) -> [f64; 3] {
    let q = a.trace() / 3.0;
    let off = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * off;
    if p2 <= 0.0 || p2.is_nan() {
        return [q; 3];
    }
    let p = (p2 / 6.0).sqrt();
    let b = (a - Matrix3::from_diagonal_element(q)) / p;
    let phi = (b.determinant() / 2.0).clamp(-1.0, 1.0).acos() / 3.0;
    let largest = q + 2.0 * p * phi.cos();
    let smallest = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let middle = (3.0 * q - largest - smallest).clamp(smallest, largest);
    [smallest, middle, largest]
}

/// Normal of each point from its `k` nearest neighbours, oriented towards the sensor at the
/// origin. Where the `k` nearest lie on one ring (a sparse LiDAR close to a wall), `4 k`
/// neighbours reach the next ring; `None` where even they do not span a plane.
pub fn estimate_normals(points: &[Point3<f64>], k: usize) -> Vec<Option<Vector3<f64>>> {
    let tree = KdTree::new(points);
    // Each worker takes a run of points in scan order: consecutive queries bound each other.
    points
        .par_iter()
        .map_init(
            || (Vec::new(), ChainedQueries::default(), false),
            |(neighbours, chain, wide), p| {
                let n = if *wide {
                    // The previous point needed `4 k`: along a ring this one likely does too,
                    // so ask for them at once. Their first `k` are the `k` nearest.
                    chain.nearest(&tree, p, 4 * k, neighbours);
                    let narrow = plane_normal(points, &neighbours[..k.min(neighbours.len())]);
                    *wide = narrow.is_none();
                    narrow.or_else(|| plane_normal(points, neighbours))
                } else {
                    chain.nearest(&tree, p, k, neighbours);
                    plane_normal(points, neighbours).or_else(|| {
                        *wide = true;
                        chain.nearest(&tree, p, 4 * k, neighbours);
                        plane_normal(points, neighbours)
                    })
                }?;
                Some(if n.dot(&-p.coords) < 0.0 { -n } else { n })
            },
        )
        .collect()
}

/// Subsamples a scan and estimates its normals.
pub fn prepare_scan(points_lidar: &[Point3<f64>], config: &IcpConfig) -> PreparedScan {
    let points_lidar = subsample_by_density(points_lidar, config.max_density_points_per_m3);
    let normals_lidar = estimate_normals(&points_lidar, config.normal_neighbours);
    PreparedScan { points_lidar, normals_lidar }
}

/// One association: scan point and plan point in the map frame, plan normal facing the sensor.
struct Association {
    distance_m: f64,
    p_map: Point3<f64>,
    q_map: Point3<f64>,
    n_map: Vector3<f64>,
}

/// The associations of the scan at `map_from_lidar`, into `out` (reused across iterations).
fn associate(
    plan: &MeshIndex,
    scan: &PreparedScan,
    map_from_lidar: &Isometry3<f64>,
    config: &IcpConfig,
    out: &mut Vec<Association>,
) {
    let sensor = Point3::from(map_from_lidar.translation.vector);
    let cos_max = config.max_normal_angle_rad.cos();
    out.clear();
    let associations = scan.points_lidar.par_iter().zip(scan.normals_lidar.par_iter()).filter_map(|(p, n)| {
        let p_map = map_from_lidar * p;
        let closest = plan.closest_point_within(&p_map, config.max_association_distance_m)?;
        let towards_sensor = closest.normal.dot(&(sensor - closest.point)) >= 0.0;
        let facing = if towards_sensor { closest.normal } else { -closest.normal };
        // The paper's normal test, with the scan normal facing the sensor and the plan's
        // outward normal as it is: the back of a wall fails it, so a scan cannot slide a
        // wall's thickness and sit on the wall's far face. Points without a normal (rings
        // on the floor) skip the test.
        if let Some(n) = n {
            let plan_normal = if config.two_sided_plan { facing } else { closest.normal };
            if (map_from_lidar.rotation * n).dot(&plan_normal) < cos_max {
                return None;
            }
        }
        Some(Association { distance_m: closest.distance_m, p_map, q_map: closest.point, n_map: facing })
    });
    out.par_extend(associations);
}

/// Keeps the `ratio` closest associations.
fn trim(associations: &mut Vec<Association>, ratio: f64) {
    let keep = ((associations.len() as f64) * ratio).ceil() as usize;
    if keep < associations.len() && keep > 0 {
        associations.select_nth_unstable_by(keep - 1, |a, b| a.distance_m.total_cmp(&b.distance_m));
        associations.truncate(keep);
    }
}

/// One linearised point-to-plane step about `center`: the rotation vector and translation that
/// move the scan onto the plan's planes, and how well the associations constrain the
/// translation; `None` if the system is singular. Along a direction that fewer than
/// `min_direction_weight` of the normals face, the position is held at the prior (the
/// prediction) instead of solved, so the pose cannot slide with noise or repeated features
/// along a corridor (after Zhang et al. 2016, "solution remapping"). `from_prior` is the
/// current position minus the prior's.
fn solve_step(
    associations: &[Association],
    center: &Point3<f64>,
    dof: Dof,
    min_direction_weight: f64,
    from_prior: &Vector3<f64>,
) -> Option<(Vector3<f64>, Vector3<f64>, Constraint)> {
    let count = associations.len();
    let normal_outer: Matrix3<f64> = associations.iter().map(|a| a.n_map * a.n_map.transpose()).sum();
    let eigen = normal_outer.symmetric_eigen();
    let constraint = Constraint::of(&eigen);
    // A prior `w |d . (position - prior)|^2` on each weak direction d, w as strong as all the
    // normals together: the step along d takes the position back to the prior.
    let mut damping = Matrix3::zeros();
    for (value, vector) in eigen.eigenvalues.iter().zip(eigen.eigenvectors.column_iter()) {
        if *value < min_direction_weight {
            damping += count as f64 * vector * vector.transpose();
        }
    }
    // The normal equations in all six parameters (rotation vector, then translation), the
    // weak directions' prior on the translation; fewer degrees of freedom solve a sub-system.
    let mut ata = Matrix6::zeros();
    let mut atb = Vector6::zeros();
    for a in associations {
        let arm = a.p_map - center;
        let j = Vector6::from_iterator(arm.cross(&a.n_map).iter().chain(a.n_map.iter()).copied());
        let r = (a.p_map - a.q_map).dot(&a.n_map);
        ata += j * j.transpose();
        atb += j * r;
    }
    let mut block = ata.fixed_view_mut::<3, 3>(3, 3);
    block += damping;
    let mut tail = atb.fixed_rows_mut::<3>(3);
    tail += damping * from_prior;
    let free: &[usize] = match dof {
        Dof::Six => &[0, 1, 2, 3, 4, 5],
        // Yaw and the translation: roll and pitch kept.
        Dof::Four => &[2, 3, 4, 5],
        // Yaw, x and y: height, roll and pitch kept.
        Dof::Three => &[2, 3, 4],
    };
    let solved = ata.select_rows(free).select_columns(free).cholesky()?.solve(&(-atb.select_rows(free)));
    let mut x = Vector6::zeros();
    for (k, &parameter) in free.iter().enumerate() {
        x[parameter] = solved[k];
    }
    Some((x.fixed_rows::<3>(0).into_owned(), x.fixed_rows::<3>(3).into_owned(), constraint))
}

/// Share of associations the coarse iterations keep (see [`register`]).
const COARSE_TRIMMED_RATIO: f64 = 0.95;

/// Registers a prepared scan against the plan, starting from `map_from_lidar_prior` (the
/// previous pose or a prediction from it).
pub fn register(
    plan: &MeshIndex,
    scan: &PreparedScan,
    map_from_lidar_prior: &Isometry3<f64>,
    config: &IcpConfig,
) -> IcpResult {
    let mut result = IcpResult {
        map_from_lidar: *map_from_lidar_prior,
        iterations: 0,
        converged: false,
        associations: 0,
        rms_residual_m: f64::NAN,
        constraint: Constraint::NONE,
        failure: None,
    };
    if scan.points_lidar.len() < config.min_points {
        result.failure =
            Some(IcpFailure::TooFewPoints { points: scan.points_lidar.len(), min_points: config.min_points });
        return result;
    }
    let mut pose = *map_from_lidar_prior;
    let (mut last_step_m, mut last_step_rad) = (f64::INFINITY, f64::INFINITY);
    // Coarse to fine: trimming drops the farthest associations, which far from the solution are
    // the ones that say where to go (a wall 20 cm off), so first converge on nearly all
    // associations within the maximum distance, then refine with the configured trimming.
    // "Nearly": the farthest 5 % are clutter up to 2 m from the plan, whose pull on the floor
    // sinks a scan by decimetres (a cluttered garage: z 0.26 m low with every association, true
    // to a centimetre without them).
    let coarse_ratio = COARSE_TRIMMED_RATIO.max(config.trimmed_ratio);
    let coarse_iterations = if config.trimmed_ratio < 1.0 { config.max_iterations / 2 } else { 0 };
    let mut coarse = coarse_iterations > 0;
    let mut associations = Vec::with_capacity(scan.points_lidar.len());
    for iteration in 1..=config.max_iterations {
        result.iterations = iteration;
        let ratio = if coarse { coarse_ratio } else { config.trimmed_ratio };
        associate(plan, scan, &pose, config, &mut associations);
        trim(&mut associations, ratio);
        result.associations = associations.len();
        let center = Point3::from(pose.translation.vector);
        let step = if associations.len() < 6 {
            None
        } else {
            let from_prior = pose.translation.vector - map_from_lidar_prior.translation.vector;
            solve_step(&associations, &center, config.dof, config.min_direction_weight, &from_prior)
        };
        let Some((rotation, translation, constraint)) = step else {
            result.map_from_lidar = pose;
            result.failure = Some(if associations.len() < 6 {
                IcpFailure::TooFewAssociations { associations: associations.len() }
            } else {
                IcpFailure::Degenerate
            });
            return result;
        };
        result.constraint = constraint;
        // pose <- translate(center) * R * translate(-center) * translate(t) * pose
        let step_rotation = UnitQuaternion::from_scaled_axis(rotation);
        let about_center = Translation3::from(center.coords) * step_rotation * Translation3::from(-center.coords);
        pose = planloc_protocol::compose(&(Translation3::from(translation) * about_center), &pose);
        let sum_sq: f64 = associations.iter().map(|a| (a.p_map - a.q_map).dot(&a.n_map).powi(2)).sum();
        result.rms_residual_m = (sum_sq / associations.len() as f64).sqrt();
        (last_step_m, last_step_rad) = (translation.norm(), rotation.norm());
        // The coarse phase converges tighter: a slow slide along a weakly constrained direction
        // takes small steps, and the trimming of the fine phase would freeze it in place.
        let tighten = if coarse { 0.1 } else { 1.0 };
        let small = last_step_rad < tighten * config.min_rotation_step_rad
            && last_step_m < tighten * config.min_translation_step_m;
        if coarse && (small || iteration >= coarse_iterations) {
            coarse = false;
        } else if small {
            result.converged = true;
            break;
        }
    }
    result.map_from_lidar = pose;
    let jump = planloc_protocol::relative(map_from_lidar_prior, &pose);
    let (jump_m, jump_rad) = (jump.translation.vector.norm(), jump.rotation.angle());
    if jump_m > config.max_pose_jump_m || jump_rad > config.max_pose_jump_rad {
        result.failure = Some(IcpFailure::PoseJump { translation_m: jump_m, rotation_rad: jump_rad });
    } else if !result.converged {
        result.failure = Some(IcpFailure::NoConvergence { iterations: result.iterations, last_step_m, last_step_rad });
    }
    result
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use planloc_mesh::TriangleMesh;
    use rand::SeedableRng;

    /// The plan of a generated office, and scans of it by ray casting (no clutter, no noise).
    pub(crate) fn office_plan() -> MeshIndex {
        let building =
            planloc_sim::building::generate(planloc_sim::Style::Office, rand_chacha::ChaCha8Rng::seed_from_u64(2));
        MeshIndex::new(&building.plan_mesh()).unwrap()
    }

    pub(crate) fn scan_of(plan: &MeshIndex, map_from_lidar: &Isometry3<f64>) -> Vec<Point3<f64>> {
        let mut points = Vec::new();
        for ring in 0..16 {
            let elevation = (-15.0 + 2.0 * ring as f64).to_radians();
            for step in 0..1024 {
                let azimuth = std::f64::consts::TAU * step as f64 / 1024.0;
                let d = Vector3::new(elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin());
                if let Some(hit) = plan.cast_ray(
                    &Point3::from(map_from_lidar.translation.vector),
                    &(map_from_lidar.rotation * d),
                    100.0,
                ) {
                    points.push(Point3::from(d * hit.distance_m));
                }
            }
        }
        points
    }

    fn error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        let d = a.inverse() * b;
        (d.translation.vector.norm(), d.rotation.angle())
    }

    /// The constraint of associations whose plan normals are `normals`, one association each.
    fn constraint_of(normals: &[Vector3<f64>]) -> Constraint {
        let sum: Matrix3<f64> = normals.iter().map(|n| n.normalize() * n.normalize().transpose()).sum();
        Constraint::of(&sum.symmetric_eigen())
    }

    /// A corridor along x pins y; x is free, and so is the height where the floor is not
    /// registered. Whichever of x and z the eigen solver calls weakest, the free horizontal
    /// direction is x (office drive, quick demo's network: a scan held 0.36 m back along a
    /// corridor was called `tracking`, its weakest direction being the height).
    #[test]
    fn every_weak_direction_counts_for_the_free_horizontal_direction() {
        // (normals along x: a door frame or two; floor normals; the walls' tilt)
        for (x_normals, z_normals, tilt) in [(0, 0, 0.0), (0, 0, 0.3), (0, 10, 0.0), (0, 200, 0.0), (20, 5, 0.0)] {
            // Walls a little tilted mix x and z in the weak eigenvectors.
            let mut normals = vec![Vector3::new(0.0, 1.0, tilt * 0.01); 100];
            normals.extend(std::iter::repeat_n(Vector3::x(), x_normals));
            normals.extend(std::iter::repeat_n(Vector3::z(), z_normals));
            let c = constraint_of(&normals);
            let case = format!("{x_normals} x and {z_normals} floor normals, {c:?}");
            let [x, y] = c.weak_horizontal(30.0).unwrap_or_else(|| panic!("{case}"));
            assert!(x.abs() > 0.99 && y.abs() < 0.1, "{case}: ({x}, {y})");
        }
        // A room pins both horizontal directions; a missing floor leaves only the height free.
        let room = [vec![Vector3::x(); 100], vec![Vector3::y(); 100]].concat();
        assert_eq!(constraint_of(&room).weak_horizontal(30.0), None);
        let with_floor = [room, vec![Vector3::z(); 100]].concat();
        assert_eq!(constraint_of(&with_floor).weak_horizontal(30.0), None);
        // A slanted direction with little horizontal share is not a horizontal weakness.
        let steep = [vec![Vector3::x(); 100], vec![Vector3::y(); 100], vec![Vector3::new(0.0, 0.3, 1.0); 5]].concat();
        assert_eq!(constraint_of(&steep).weak_horizontal(30.0), None);
    }

    #[test]
    fn icp_recovers_a_known_transform_to_millimetres() {
        let plan = office_plan();
        let truth = Isometry3::from_parts(
            Translation3::new(6.0, 7.0, 1.0),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.4),
        );
        let config = IcpConfig { min_translation_step_m: 1e-4, min_rotation_step_rad: 1e-5, ..IcpConfig::default() };
        let scan = prepare_scan(&scan_of(&plan, &truth), &config);
        let start = Translation3::new(0.2, -0.15, 0.05)
            * truth
            * UnitQuaternion::from_euler_angles(0.0, 0.0, 3f64.to_radians());
        let result = register(&plan, &scan, &start, &config);
        let (dt, dr) = error(&truth, &result.map_from_lidar);
        assert!(result.failure.is_none(), "{:?}", result.failure);
        assert!(dt < 0.005 && dr < 0.1f64.to_radians(), "error {dt} m, {} deg", dr.to_degrees());
    }

    #[test]
    fn the_plan_grid_gives_the_bvh_registration() {
        let plan = office_plan();
        let gridded = MeshIndex::new(plan.mesh()).unwrap().with_closest_point_grid(0.2, 2.0);
        let truth = Isometry3::from_parts(
            Translation3::new(6.0, 7.0, 1.0),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.4),
        );
        let config = IcpConfig::default();
        let scan = prepare_scan(&scan_of(&plan, &truth), &config);
        let start = Translation3::new(0.2, -0.15, 0.05) * truth;
        let (a, b) = (register(&plan, &scan, &start, &config), register(&gridded, &scan, &start, &config));
        assert!(a.failure.is_none() && b.failure.is_none(), "{:?} {:?}", a.failure, b.failure);
        assert_eq!(a.iterations, b.iterations);
        let (dt, dr) = error(&a.map_from_lidar, &b.map_from_lidar);
        assert!(dt < 1e-6 && dr < 1e-7, "{dt} m, {dr} rad apart");
    }

    /// ICP in `dof` degrees of freedom, iterating to a tenth of a millimetre.
    fn converging_tightly(dof: Dof) -> IcpConfig {
        IcpConfig { dof, min_translation_step_m: 1e-4, min_rotation_step_rad: 1e-5, ..IcpConfig::default() }
    }

    #[test]
    fn four_dof_keeps_roll_and_pitch_and_finds_yaw() {
        let plan = office_plan();
        let truth =
            Isometry3::from_parts(Translation3::new(6.0, 7.0, 1.0), UnitQuaternion::from_euler_angles(0.0, 0.0, -0.7));
        let config = converging_tightly(Dof::Four);
        let scan = prepare_scan(&scan_of(&plan, &truth), &config);
        let start = Translation3::new(0.15, 0.1, 0.0) * truth * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05);
        let result = register(&plan, &scan, &start, &config);
        let (dt, dr) = error(&truth, &result.map_from_lidar);
        assert!(dt < 0.005 && dr < 0.1f64.to_radians(), "error {dt} m, {} deg", dr.to_degrees());
        let (roll, pitch, _) = result.map_from_lidar.rotation.euler_angles();
        assert!(roll.abs() < 1e-9 && pitch.abs() < 1e-9);
    }

    #[test]
    fn three_dof_keeps_height_and_tilt_and_finds_x_y_and_yaw() {
        let plan = office_plan();
        let tilt = UnitQuaternion::from_euler_angles(0.01, -0.02, 0.0);
        let truth = Isometry3::from_parts(
            Translation3::new(6.0, 7.0, 1.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, -0.7) * tilt,
        );
        let config = converging_tightly(Dof::Three);
        let scan = prepare_scan(&scan_of(&plan, &truth), &config);
        let start = Translation3::new(0.15, 0.1, 0.0) * UnitQuaternion::from_euler_angles(0.0, 0.0, 0.05) * truth;
        let result = register(&plan, &scan, &start, &config);
        let (dt, dr) = error(&truth, &result.map_from_lidar);
        assert!(dt < 0.005 && dr < 0.1f64.to_radians(), "error {dt} m, {} deg", dr.to_degrees());
        // Height and tilt are the start's, to rounding: only x, y and yaw were solved.
        assert!((result.map_from_lidar.translation.z - start.translation.z).abs() < 1e-12);
        let up = |pose: &Isometry3<f64>| pose.rotation.inverse() * Vector3::z();
        assert!(up(&result.map_from_lidar).angle(&up(&start)) < 1e-9);
    }

    #[test]
    fn too_few_points_and_empty_scans_are_failures_not_panics() {
        let plan = office_plan();
        let config = IcpConfig::default();
        let pose = Isometry3::translation(6.0, 7.0, 1.0);
        for points in [vec![], vec![Point3::new(1.0, 0.0, 0.0); 10]] {
            let result = register(&plan, &prepare_scan(&points, &config), &pose, &config);
            assert!(matches!(result.failure, Some(IcpFailure::TooFewPoints { .. })), "{:?}", result.failure);
            assert_eq!(result.map_from_lidar, pose);
        }
    }

    #[test]
    fn a_scan_far_from_the_plan_fails_without_moving_the_pose_wildly() {
        let plan = office_plan();
        let config = IcpConfig::default();
        let truth = Isometry3::translation(6.0, 7.0, 1.0);
        let scan = prepare_scan(&scan_of(&plan, &truth), &config);
        // Start 50 m away: nothing associates within 2 m.
        let start = Isometry3::translation(56.0, 7.0, 1.0);
        let result = register(&plan, &scan, &start, &config);
        assert!(result.failure.is_some());
    }

    #[test]
    fn density_subsampling_caps_points_per_voxel() {
        let dense: Vec<Point3<f64>> = (0..1000).map(|i| Point3::new(0.05 + i as f64 * 1e-5, 0.05, 0.05)).collect();
        assert_eq!(subsample_by_density(&dense, 10_000.0).len(), 10);
        let sparse: Vec<Point3<f64>> = (0..100).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert_eq!(subsample_by_density(&sparse, 10_000.0).len(), 100);
        let _ = TriangleMesh::default();
    }

    #[test]
    fn closed_form_normals_match_the_iterative_eigensolver() {
        use rand::Rng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut checked = 0;
        for _ in 0..2000 {
            // Noisy patches of every shape: lines, planes, blobs, at any orientation.
            let axes = [rng.random_range(0.0..1.0), rng.random_range(0.0..1.0), rng.random_range(0.0..0.1f64)];
            let rotation = UnitQuaternion::from_euler_angles(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
            );
            let points: Vec<Point3<f64>> = (0..10)
                .map(|_| {
                    let local = Vector3::from_fn(|i, _| axes[i] * rng.random_range(-1.0..1.0));
                    Point3::new(5.0, -3.0, 1.0) + rotation * local
                })
                .collect();
            let neighbours: Vec<(f64, u32)> = (0..10).map(|i| (0.0, i)).collect();
            let mut covariance = Matrix3::zeros();
            let mean = points.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / 10.0;
            for p in &points {
                covariance += (p.coords - mean) * (p.coords - mean).transpose();
            }
            let eigen = covariance.symmetric_eigen();
            let mut values: Vec<f64> = eigen.eigenvalues.iter().copied().collect();
            values.sort_by(f64::total_cmp);
            let closed = symmetric_eigenvalues(&covariance);
            for (a, b) in closed.iter().zip(&values) {
                assert!((a - b).abs() < 1e-9 * values[2], "{closed:?} {values:?}");
            }
            let expected = values[1] >= 0.1 * values[2];
            assert_eq!(plane_normal(&points, &neighbours).is_some(), expected);
            if let Some(n) = plane_normal(&points, &neighbours) {
                let smallest = (0..3).min_by(|&a, &b| eigen.eigenvalues[a].total_cmp(&eigen.eigenvalues[b])).unwrap();
                let reference = eigen.eigenvectors.column(smallest).into_owned();
                assert!(n.dot(&reference).abs() > 1.0 - 1e-9, "{n:?} {reference:?}");
                checked += 1;
            }
        }
        assert!(checked > 500, "{checked}");
    }

    #[test]
    fn normals_match_a_brute_force_reference_along_sparse_rings() {
        // A 16-beam scan: near walls the 10 nearest lie on one ring, in runs along it, so
        // the wide neighbourhood is asked for first (predicted from the previous point) as
        // well as after the narrow one.
        let plan = office_plan();
        let truth = Isometry3::from_parts(
            Translation3::new(6.0, 7.0, 1.0),
            UnitQuaternion::from_euler_angles(0.01, -0.02, 0.4),
        );
        let config = IcpConfig::default();
        let points = subsample_by_density(&scan_of(&plan, &truth), config.max_density_points_per_m3);
        let k = config.normal_neighbours;
        let nearest = |p: &Point3<f64>, k: usize| {
            let mut all: Vec<(f64, u32)> =
                points.iter().enumerate().map(|(i, q)| ((q - p).norm_squared(), i as u32)).collect();
            let order = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
            all.select_nth_unstable_by(k - 1, order);
            all.truncate(k);
            all.sort_by(order);
            all
        };
        let narrow: Vec<Option<Vector3<f64>>> = points.iter().map(|p| plane_normal(&points, &nearest(p, k))).collect();
        let runs = narrow.windows(2).filter(|w| w[0].is_none() && w[1].is_none()).count();
        let ends = narrow.windows(2).filter(|w| w[0].is_none() && w[1].is_some()).count();
        assert!(runs > 1000 && ends > 100, "{runs} {ends}");
        let estimated = estimate_normals(&points, k);
        for (i, p) in points.iter().enumerate() {
            let expected = narrow[i]
                .or_else(|| plane_normal(&points, &nearest(p, 4 * k)))
                .map(|n| if n.dot(&-p.coords) < 0.0 { -n } else { n });
            match (estimated[i], expected) {
                (Some(a), Some(b)) => assert!((a - b).norm() < 1e-9, "point {i}: {a:?} {b:?}"),
                (a, b) => assert_eq!(a, b, "point {i}"),
            }
        }
    }

    #[test]
    fn normals_of_a_plane_point_towards_the_sensor() {
        let points: Vec<Point3<f64>> =
            (0..400).map(|i| Point3::new(2.0, (i % 20) as f64 * 0.1 - 1.0, (i / 20) as f64 * 0.1 - 1.0)).collect();
        for n in estimate_normals(&points, 10).into_iter().flatten() {
            assert!((n - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-6, "{n:?}");
        }
    }
}
