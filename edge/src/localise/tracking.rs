//! Tracking the robot through a mission, scan by scan: ICP from a predicted pose in x, y and yaw
//! (the robot stays on its floor), a health score for every scan, and recovery when the robot
//! is lost.
//!
//! The prediction is the last pose moved by the odometry's motion since the last scan, where
//! the bag has odometry (`tracking.use_odometry`), as AMCL's motion model does; else by the
//! last poses' constant velocity. Odometry drifts a few percent, but it does not feed back: a
//! velocity made from the poses carries one fit's slide along a corridor into the next scans,
//! and through a stretch of weak scans to an alias metres away, that looks like tracking.
//!
//! Health has three parts: the inlier share (scan points within `inlier_distance_m` of the plan
//! after registration), the residual, and how well the associations constrain the translation
//! ([`Constraint`]: a corridor leaves its length free, and the pose is then `weak`). A scan is
//! bad when ICP fails or its inlier share drops below an absolute floor or well below the recent
//! good scans' median, and `suspect` when it sags; `lost_after_bad_scans` bad scans in a row make
//! the robot lost. A lost robot searches for itself ([`crate::localise::relocalise`]): in windows
//! around its last poses, widening, and over the whole plan. The odometry carries those poses along
//! while the robot is lost, and the windows widen by its drift (in yaw too); without odometry they
//! widen by how far the robot may have driven, in the yaw of `tracking.recovery_yaw_deg`. The
//! windows, one search for all of them, are searched at every lost scan; the whole plan (seconds on
//! two cores in an office) at the first, then after 1, 3, 7, ... scans, at most
//! `tracking.max_global_search_interval_scans` apart. The back-off counts scans, not milliseconds,
//! so a replayed mission searches where the robot did. Every candidate is checked by ICP, and every
//! place that fits about as well as the best becomes a hypothesis: in a building of repeated rooms
//! one scan fits several, so the pose is `ambiguous` (flagged) until the drive leaves one. With no
//! initial pose the first scan is found the same way, as a real robot must.
//! The odometry (and an initial pose, until the first scan fits) is a prior on the place: a
//! tracking fit that ends beyond its window around the prediction is bad, a place beyond it is
//! taken from a search only when it fits confidently, and a place within it wins ties; a search
//! around a tracked pose lets that pose compete with the candidates. Repeated bays, corridors
//! and scans that disagree with the plan for a moment (a partition, a glass wall) fit some place
//! metres off as well as the true one; the wheels say which is which.
//! A run of suspect scans searches the plan once too: a robot carried to a place that looks
//! alike (a garage's bays) fits there passably and would otherwise never call itself lost. A
//! badly fitting or doubtful scan is first re-seeded by a small search around its prediction
//! (a sharp turn, a U-turn in a corridor). With `tracking.floor_from_scan` (the default) or
//! `icp.dof = "3"` the robot stands on its floor: once fits have agreed with the floor
//! measured in the raw scans ([`crate::localise::floor`]) on the LiDAR's height, every fit
//! starts at that height and the measured tilt, and a doubtful fit that left the floor is
//! redone in x, y and yaw. In a segmented scan a fit that tilts the LiDAR away from the floor
//! measured in the scan is bad however well it scores: a tracking fit is then redone in x, y and
//! yaw from the floor, and a re-seed around the prediction is dropped. Without segmentation
//! clutter tilts right fits too, so the tilt is not checked there; nor are a lost or starting
//! robot's search candidates (rejecting the tilted ones made a garage's global start settle on
//! its mirror image).

use crate::floorplan::Floorplan;
use crate::localise::floor::{FloorUnder, measure_floor};
use crate::localise::icp::{Constraint, IcpFailure, IcpResult, PreparedScan, prepare_scan, register};
use crate::localise::relocalise::{
    Candidate, SearchScan, SearchWindow, candidate_pose, normalise_angle, same_start, search, search_windows,
};
use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion};
use planloc_config::{Dof, IcpConfig, TrackingConfig};
use planloc_protocol::{compose, relative};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::VecDeque;
use std::time::Instant;

/// What the robot knows about its pose at one scan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrackingState {
    /// The scan fits the plan and pins every direction.
    Tracking,
    /// The scan fits, but one horizontal direction is barely constrained (a corridor): the
    /// pose along it is the prediction's, not a measurement.
    Weak,
    /// The scan fits worse than the recent ones: tracked on, but not trusted; a bad fit (the
    /// pose is then the prediction), `lost_after_bad_scans` in a row and the robot is lost.
    Suspect,
    /// Several places fit the scans about as well (repeated rooms after a search): the pose is
    /// the best of them until the drive tells them apart.
    Ambiguous,
    /// Lost: the pose is a guess until a search finds the robot again.
    Lost,
}

impl TrackingState {
    /// The state's name, as in reports, the poses CSV and `RobotStatus`.
    pub fn name(self) -> &'static str {
        match self {
            TrackingState::Tracking => "tracking",
            TrackingState::Weak => "weak",
            TrackingState::Suspect => "suspect",
            TrackingState::Ambiguous => "ambiguous",
            TrackingState::Lost => "lost",
        }
    }

    /// Whether this pose is flagged as untrustworthy (everything but `Tracking`).
    pub fn flagged(self) -> bool {
        self != TrackingState::Tracking
    }
}

/// Which search found (or failed to find) the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SearchKind {
    /// Around the given initial pose.
    Initial,
    /// In a window around the last good pose.
    Local,
    /// Over the whole plan.
    Global,
}

/// One search for the robot's pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Relocalisation {
    /// Where the best fit came from, or the widest kind searched when none fits.
    pub kind: SearchKind,
    pub found: bool,
    /// Wall time of every search and check of this scan, milliseconds.
    pub ms: f64,
    /// Candidates checked by ICP.
    pub candidates_checked: usize,
}

/// The health of one scan's pose.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScanHealth {
    pub state: TrackingState,
    /// Share of the (subsampled) scan within `inlier_distance_m` of the plan.
    pub inlier_share: f64,
    /// Share of a sample of the scan that lies behind a plan surface (a LiDAR sees no wall
    /// through; a wrong pose does).
    pub see_through_share: f64,
    pub rms_residual_m: f64,
    /// The translation's constraint weights, ascending ([`Constraint`]), in associations.
    pub constraint: [f64; 3],
    /// The barely constrained horizontal direction, when `state` is `weak` (unit, map frame).
    pub weak_direction_xy: Option<[f64; 2]>,
    /// Set on scans where the robot searched for itself.
    pub relocalisation: Option<Relocalisation>,
    /// The tracker declared itself lost at this scan (the search may have found it at once).
    pub lost_declared: bool,
}

/// The result of registering one scan from one start.
#[derive(Debug, Clone)]
struct Fit {
    icp: IcpResult,
    inlier_share: f64,
    /// Share of sampled scan points that lie behind a plan surface ([`see_through_share`]).
    see_through_share: f64,
    /// How far the fit tilts the LiDAR from the floor measured in the scan, radians, where the
    /// robot stands on a measured floor and the scan was segmented
    /// ([`Localiser::tilt_from_floor`]).
    tilt_from_floor_rad: Option<f64>,
    /// A tracking fit that ended beyond the odometry's window around its prediction
    /// ([`Localiser::beyond_odometry`]): ICP ran off to another place.
    ran_off_odometry: bool,
}

impl Fit {
    /// Tilted off the floor the scan shows: a robot on the floor does not tilt away from it,
    /// so the fit is wrong however well it scores.
    fn tilted(&self) -> bool {
        self.tilt_from_floor_rad.is_some_and(|tilt| tilt > MAX_TILT_FROM_FLOOR_RAD)
    }

    fn converged(&self) -> bool {
        matches!(self.icp.failure, None | Some(IcpFailure::NoConvergence { .. }))
    }
}

/// How far a fit can be trusted ([`Localiser::grade`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Grade {
    Bad,
    Doubtful,
    Confident,
}

/// Good scans whose inlier shares set the relative threshold.
const RECENT_SCANS: usize = 30;

/// A search keeps every candidate whose fit is within this inlier share of the best one. Without
/// segmentation, parked cars make a garage's true place fit worse than a mirrored corner (0.57
/// against 0.69 in garage seed 121): 0.1 lost the truth there, 0.15 keeps it, and the drive
/// tells them apart.
const HYPOTHESIS_MARGIN: f64 = 0.15;

/// A hypothesis is dropped once its inlier shares, summed over scans, trail the best one's by
/// this much.
const MAX_HYPOTHESIS_DEFICIT: f64 = 0.6;

/// After this many weak or suspect scans in a row the next confident one is checked for
/// aliases ([`Localiser::check_after_uncertain`]).
const ALIAS_CHECK_SCANS: usize = 3;

/// After this many suspect scans in a row the plan is searched (once per run of them).
const SUSPECT_SEARCH_SCANS: usize = 3;

/// Floor measurements whose median height is the LiDAR's height ([`Localiser::update_floor`]).
const FLOOR_SCANS: usize = 31;

/// A floor measured farther than this from the LiDAR's height is something else (desks hiding
/// the floor), metres; a fit within this of a measurement agrees with it.
const FLOOR_HEIGHT_TOLERANCE_M: f64 = 0.05;

/// The LiDAR's height over the floor is known once this many scans' fits agreed with their
/// floor measurements ([`Localiser::mount_height_m`]) ...
const MOUNT_AGREEING_SCANS: usize = 5;
/// ... and it is the median of the last this many that did.
const MOUNT_HEIGHT_SCANS: usize = 101;

/// A fit whose LiDAR is this far above or below its height over the measured floor has left
/// the floor ([`Localiser::fit_from_prediction`]), metres.
const OFF_FLOOR_M: f64 = 0.25;

/// A fit tilted this far from the floor measured in its own scan is bad ([`Fit::tilted`]),
/// radians. Both are the same LiDAR's tilt in one scan: over a 1500-scan office drive they
/// agreed within 3.9 degrees on every confident fit (0.06 at the median), and the drive's one
/// unnoticed loss was a confident fit tilted 12 degrees.
const MAX_TILT_FROM_FLOOR_RAD: f64 = 6.0 * std::f64::consts::PI / 180.0;

/// The window around a prediction that [`Localiser::refit_by_search`] searches.
const REFIT_RADIUS_M: f64 = 1.0;
const REFIT_YAW_RAD: f64 = std::f64::consts::FRAC_PI_4;

/// The yaw half-range of the windows around poses the odometry carried, radians, and how much
/// it widens per metre driven: wheel odometry drifts 1-2 degrees a metre (the simulator's
/// `hard` odometry 2), and a window of every heading costs some 900 yaw steps.
const ODOMETRY_YAW_SLACK_RAD: f64 = 0.25;
const ODOMETRY_YAW_DRIFT_RAD_PER_M: f64 = 0.05;

/// Where the odometry carries the robot's poses, a place farther than this (plus the
/// odometry's drift since the last good scan) from all of them contradicts it, metres
/// ([`Localiser::beyond_odometry`]). The simulator's `paper` odometry drifts 2 % of the distance
/// and 2 cm a step.
const ODOMETRY_WINDOW_M: f64 = 0.5;

/// A lost robot's windows around its last poses widen to at most this half-width, metres;
/// wider, they cost what the plan-wide search costs, which backs off instead.
const MAX_LOCAL_RADIUS_M: f64 = 10.0;

/// A lost robot says so again every this many scans (failed local searches log at debug).
const LOST_REMINDER_SCANS: usize = 50;

/// What a bad scan adds to a hypothesis's deficit while it coasts.
const COASTING_DEFICIT: f64 = 0.15;

/// Odometry is not trusted across a longer gap between scans (a dropped stretch of the bag).
const MAX_ODOMETRY_GAP_S: f64 = 1.0;

/// Hypotheses closer than this (and this much yaw) are one.
const SAME_HYPOTHESIS_M: f64 = 0.5;
const SAME_HYPOTHESIS_RAD: f64 = 0.2;

/// One place the robot may be: after a search in a building of repeated rooms, several fit
/// the scan equally well, and only the drive that follows tells them apart.
#[derive(Debug, Clone)]
struct Hypothesis {
    map_from_lidar: Isometry3<f64>,
    /// previous_from_current of its last step.
    velocity: Isometry3<f64>,
    /// How far its inlier shares trail the best hypothesis's, summed over scans.
    deficit: f64,
    /// It fitted badly at the last scan and coasts on its prediction (one scan only).
    coasting: bool,
}

/// The localiser of one robot: feed it scans in order.
#[derive(Debug, Clone)]
pub struct Localiser {
    icp: IcpConfig,
    tracking: TrackingConfig,
    initial_map_from_lidar: Option<Isometry3<f64>>,
    /// Where the robot may be, best first; one while tracking, none while lost.
    hypotheses: Vec<Hypothesis>,
    /// The pose given for the last scan (good or not).
    previous: Option<Isometry3<f64>>,
    /// The last scan's stamp.
    previous_stamp_ns: Option<u64>,
    /// The gap before the last scan, seconds: the hypotheses' velocities span it.
    previous_gap_s: Option<f64>,
    /// The last scan's odometry (`odom_from_lidar`), where the input has it.
    previous_odometry: Option<Isometry3<f64>>,
    /// The last good pose and the scans since it.
    last_good: Option<Isometry3<f64>>,
    /// Every hypothesis at the last good scan, carried along by the odometry since (where the
    /// input has it): a lost robot searches around each.
    anchors: Vec<Isometry3<f64>>,
    scans_since_good: usize,
    /// How much wider than configured the windows around the anchors are: what the robot may
    /// have moved, or the odometry drifted, since the last good scan, metres.
    recovery_slack_m: f64,
    /// The odometry's distance since the last good scan; `None` once a scan came without it,
    /// and before the first good scan.
    odometry_since_good_m: Option<f64>,
    /// Plan-wide searches that found nothing since the last good scan, and the lost scans to
    /// wait before the next one (`tracking.max_global_search_interval_scans`).
    global_searches_failed: u32,
    scans_to_next_global: usize,
    bad_in_row: usize,
    /// The best hypothesis's last motion, for hypotheses a search makes.
    last_velocity: Isometry3<f64>,
    /// Weak or suspect scans since the last confident one.
    uncertain_scans: usize,
    /// Suspect scans in a row, and whether the plan was searched in this run of them.
    suspect_in_row: usize,
    searched_while_suspect: bool,
    recent_inlier_shares: VecDeque<f64>,
    /// The floor under the robot (where each fit starts in height and tilt), and the heights
    /// the last scans measured.
    floor: Option<FloorUnder>,
    floor_heights: VecDeque<f64>,
    /// The measured floor heights that fits agreed with ([`Localiser::mount_height_m`]).
    agreed_heights: VecDeque<f64>,
    /// The LiDAR's tilt from the last floor measured at about the usual height
    /// ([`FloorUnder::level_from_lidar`]), known before the LiDAR's height is: a desk top,
    /// taken for the floor at first, is level too.
    measured_level: Option<UnitQuaternion<f64>>,
    /// Whether segmentation chose this scan's points ([`Localiser::step`]). Only then does a
    /// fit's tilt from the measured floor tell a wrong fit ([`Localiser::tilt_from_floor`]).
    scan_segmented: bool,
}

/// What [`Localiser::step`] gives for one scan.
#[derive(Debug, Clone)]
pub struct StepResult {
    pub map_from_lidar: Isometry3<f64>,
    pub health: ScanHealth,
    pub icp_iterations: usize,
    pub failure: Option<IcpFailure>,
    /// Points after subsampling.
    pub points_registered: usize,
}

/// Why a scan could not be localised at all.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackingError {
    #[error("the plan has no walls to search and no initial pose was given (--initial-pose or tracking.initial_pose)")]
    NothingToSearch,
}

impl Localiser {
    /// `initial_map_from_lidar`: the first scan's pose if known; `None` searches the plan.
    pub fn new(icp: IcpConfig, tracking: TrackingConfig, initial_map_from_lidar: Option<Isometry3<f64>>) -> Localiser {
        let initial_map_from_lidar = initial_map_from_lidar.or_else(|| tracking.initial_pose.map(pose_from_xyz_yaw));
        Localiser {
            icp,
            tracking,
            initial_map_from_lidar,
            hypotheses: Vec::new(),
            previous: None,
            previous_stamp_ns: None,
            previous_gap_s: None,
            previous_odometry: None,
            last_good: None,
            anchors: Vec::new(),
            scans_since_good: 0,
            recovery_slack_m: 0.0,
            // No good scan yet: an initial pose's heading is an operator's guess.
            odometry_since_good_m: None,
            global_searches_failed: 0,
            scans_to_next_global: 0,
            bad_in_row: 0,
            last_velocity: Isometry3::identity(),
            uncertain_scans: 0,
            suspect_in_row: 0,
            searched_while_suspect: false,
            recent_inlier_shares: VecDeque::with_capacity(RECENT_SCANS),
            floor: None,
            floor_heights: VecDeque::with_capacity(FLOOR_SCANS),
            agreed_heights: VecDeque::with_capacity(MOUNT_HEIGHT_SCANS),
            measured_level: None,
            scan_segmented: false,
        }
    }

    /// Forgets where the robot was and starts again from `map_from_lidar` (an operator's pose):
    /// the next scan is fitted there, or searched for around it as an initial pose is.
    pub fn start_again_around(&mut self, map_from_lidar: Isometry3<f64>) {
        // The LiDAR's height over the floor is the mount's: it stays known.
        let agreed_heights = std::mem::take(&mut self.agreed_heights);
        *self = Localiser::new(self.icp.clone(), self.tracking.clone(), Some(map_from_lidar));
        self.agreed_heights = agreed_heights;
    }

    /// Where the robot may be, best first: one pose while tracking, several while ambiguous,
    /// none while lost.
    pub fn hypotheses(&self) -> Vec<Isometry3<f64>> {
        self.hypotheses.iter().map(|h| h.map_from_lidar).collect()
    }

    /// Localises one scan (stamped `stamp_ns`). `raw_lidar` is the whole scan, where the floor
    /// is measured (`tracking.floor_from_scan`); `kept_lidar` the points segmentation kept as
    /// background, or `None` where the scan was not segmented and every point is registered.
    /// `odom_from_lidar` is the odometry at the scan's stamp, where the input has it.
    pub fn step(
        &mut self,
        plan: &Floorplan,
        stamp_ns: u64,
        odom_from_lidar: Option<Isometry3<f64>>,
        kept_lidar: Option<&[Point3<f64>]>,
        raw_lidar: &[Point3<f64>],
    ) -> Result<StepResult, TrackingError> {
        self.scan_segmented = kept_lidar.is_some();
        let points_lidar = kept_lidar.unwrap_or(raw_lidar);
        let mut measured = None;
        if self.uses_floor() {
            let level_guess = self.previous.map_or(UnitQuaternion::identity(), |pose| level_from_lidar(&pose));
            measured = measure_floor(raw_lidar, &level_guess);
            self.update_floor(measured);
        }
        let result = self.track(plan, stamp_ns, odom_from_lidar, points_lidar)?;
        if let Some(measured) = measured {
            self.check_floor_agreement(plan, &measured, &result);
        }
        Ok(result)
    }

    /// [`Localiser::step`] after the floor is measured.
    fn track(
        &mut self,
        plan: &Floorplan,
        stamp_ns: u64,
        odom_from_lidar: Option<Isometry3<f64>>,
        points_lidar: &[Point3<f64>],
    ) -> Result<StepResult, TrackingError> {
        // The scan period bounds the motion model (0.2 s, 5 Hz, until two stamps are seen).
        let gap_s = self.previous_stamp_ns.map(|previous| stamp_ns.saturating_sub(previous) as f64 * 1e-9);
        let period_s = gap_s.unwrap_or(0.2).clamp(0.01, 1.0);
        self.previous_stamp_ns = Some(stamp_ns);
        // A velocity is one scan's motion: after a dropped scan (a robot that fell behind) the
        // gap is two periods, and so is the motion to predict.
        let velocity_scale = match (gap_s, std::mem::replace(&mut self.previous_gap_s, gap_s)) {
            (Some(gap), Some(before)) if before > 0.0 => (gap / before).clamp(0.25, 4.0),
            _ => 1.0,
        };
        // The odometry's motion since the last scan: wheels do not slide along a corridor as
        // ICP can, nor run away with one bad fit's velocity. Not across a gap in the scans.
        let odom_from_lidar = odom_from_lidar.filter(|_| self.tracking.use_odometry);
        let odometry_motion = match (std::mem::replace(&mut self.previous_odometry, odom_from_lidar), odom_from_lidar) {
            (Some(before), Some(now)) if gap_s.is_some_and(|g| g <= MAX_ODOMETRY_GAP_S) => {
                Some(relative(&before, &now))
            }
            _ => None,
        };
        self.carry_anchors(odometry_motion.as_ref());
        let scan = prepare_scan(points_lidar, &self.icp);
        if self.previous.is_none() {
            return match self.initial_map_from_lidar {
                Some(initial) => {
                    let fit = self.fit(plan, &scan, &initial);
                    if self.is_good(&fit) {
                        let hypothesis = Hypothesis {
                            map_from_lidar: fit.icp.map_from_lidar,
                            velocity: Isometry3::identity(),
                            deficit: 0.0,
                            coasting: false,
                        };
                        Ok(self.take(vec![(hypothesis, fit)], Vec::new(), None, &scan))
                    } else {
                        tracing::info!("the initial pose does not fit the scan: searching around it");
                        self.last_good = Some(initial);
                        self.anchors = vec![initial];
                        self.recover(plan, &scan, SearchKind::Initial)
                    }
                }
                None => self.recover(plan, &scan, SearchKind::Global),
            };
        }
        if self.hypotheses.is_empty() {
            return self.recover(plan, &scan, SearchKind::Local);
        }
        // Every hypothesis from its own prediction.
        let predictions: Vec<Isometry3<f64>> = self
            .hypotheses
            .iter()
            .map(|h| {
                let motion = odometry_motion.unwrap_or_else(|| scale_motion(&h.velocity, velocity_scale));
                predict(&h.map_from_lidar, &limit_motion(&motion, &self.tracking, period_s))
            })
            .collect();
        let fits: Vec<Fit> = predictions
            .iter()
            .map(|prediction| {
                let fit = self.fit_from_prediction(plan, &scan, prediction);
                // ICP from the odometry's prediction that ends far from it went to another place
                // that fits (an office at `paper`: 1.5 m off, taken as confident, lost five scans
                // later); a search may find that place, but only a confident fit overrules the
                // odometry ([`Localiser::odometry_allows`]).
                let ran_off_odometry = odometry_motion.is_some() && self.beyond_odometry(&fit.icp.map_from_lidar);
                let fit = Fit { ran_off_odometry, ..fit };
                match self.grade(&fit) {
                    Grade::Confident => fit,
                    // A doubtful fit may be ICP held along a weak direction at a prediction
                    // that went wrong (the robot turned round in a corridor): a confident fit
                    // found by search nearby replaces it.
                    Grade::Doubtful => self
                        .refit_by_search(plan, &scan, prediction)
                        .filter(|refit| self.grade(refit) == Grade::Confident)
                        .unwrap_or(fit),
                    Grade::Bad => self.refit_by_search(plan, &scan, prediction).unwrap_or(fit),
                }
            })
            .collect();
        let mut good: Vec<(Hypothesis, Fit)> = Vec::new();
        let mut coasting: Vec<Hypothesis> = Vec::new();
        for ((h, fit), prediction) in self.hypotheses.iter().zip(&fits).zip(&predictions) {
            if self.is_good(fit) {
                let velocity = relative(&h.map_from_lidar, &fit.icp.map_from_lidar);
                let next = Hypothesis {
                    map_from_lidar: fit.icp.map_from_lidar,
                    velocity,
                    deficit: h.deficit,
                    coasting: false,
                };
                good.push((next, fit.clone()));
            } else if !h.coasting {
                // One bad scan (a sharp turn, a person in front) does not end a hypothesis.
                coasting.push(Hypothesis {
                    map_from_lidar: *prediction,
                    coasting: true,
                    deficit: h.deficit + COASTING_DEFICIT,
                    ..h.clone()
                });
            }
        }
        if !good.is_empty() {
            let result = self.take(good, coasting, None, &scan);
            return Ok(self.check_after_uncertain(plan, &scan, result));
        }
        self.bad_in_row += 1;
        self.scans_since_good += 1;
        let best = &fits[0];
        if self.bad_in_row >= self.tracking.lost_after_bad_scans {
            tracing::warn!(
                "lost: {} bad scans in a row (inlier share {:.2}, {})",
                self.bad_in_row,
                best.inlier_share,
                best.icp.failure.as_ref().map_or("ICP converged".into(), |f| f.to_string())
            );
            self.hypotheses.clear();
            let mut result = self.recover(plan, &scan, SearchKind::Local)?;
            result.health.lost_declared = true;
            return Ok(result);
        }
        // One bad scan: keep predicting.
        for (h, prediction) in self.hypotheses.iter_mut().zip(&predictions) {
            h.map_from_lidar = *prediction;
        }
        self.previous = Some(predictions[0]);
        Ok(StepResult {
            map_from_lidar: predictions[0],
            health: health_of(best, TrackingState::Suspect, None, &self.icp),
            icp_iterations: best.icp.iterations,
            failure: best.icp.failure.clone(),
            points_registered: scan.points_lidar.len(),
        })
    }

    /// After a stretch of weak or suspect scans the pose may have slid (along a corridor, the
    /// motion model's guess): when the scan fits confidently again, ICP has taken the nearest
    /// match, which among repeated doors may be the wrong one. So the first confident scan after
    /// `ALIAS_CHECK_SCANS` uncertain ones searches a window as wide as the robot could have gone
    /// meanwhile, and every place that fits as well becomes a hypothesis (flagged ambiguous
    /// until the drive tells them apart).
    fn check_after_uncertain(&mut self, plan: &Floorplan, scan: &PreparedScan, result: StepResult) -> StepResult {
        match result.health.state {
            TrackingState::Weak | TrackingState::Suspect => {
                self.uncertain_scans += 1;
                self.suspect_in_row =
                    if result.health.state == TrackingState::Suspect { self.suspect_in_row + 1 } else { 0 };
                if self.suspect_in_row >= SUSPECT_SEARCH_SCANS && !self.searched_while_suspect {
                    self.searched_while_suspect = true;
                    return self.search_while_suspect(plan, scan, result);
                }
                result
            }
            TrackingState::Tracking if self.uncertain_scans >= ALIAS_CHECK_SCANS => {
                let drift_m = self.tracking.recovery_growth_m_per_scan * self.uncertain_scans as f64;
                let started = Instant::now();
                let pose = result.map_from_lidar;
                let yaw = pose.rotation.euler_angles().2;
                let window = SearchWindow {
                    center_xy: Point2::new(pose.translation.x, pose.translation.y),
                    radius_m: drift_m + 0.5,
                    yaw_rad: yaw,
                    yaw_half_range_rad: 15f64.to_radians(),
                };
                tracing::info!(
                    "confident again after {} uncertain scans: checking {drift_m:.1} m around for aliases",
                    self.uncertain_scans
                );
                self.uncertain_scans = 0;
                (self.suspect_in_row, self.searched_while_suspect) = (0, false);
                let search_scan = SearchScan::new(scan, &level_from_lidar(&pose));
                let levels = [(SearchKind::Local, vec![window])];
                self.search_levels(plan, scan, &search_scan, &levels, started, Some(&pose)).unwrap_or(result)
            }
            _ => {
                self.uncertain_scans = 0;
                (self.suspect_in_row, self.searched_while_suspect) = (0, false);
                result
            }
        }
    }

    /// A run of suspect scans: the fit is passable but worse than it was, as after a kidnap to
    /// a place that looks alike (a garage's bays). Search the whole plan once; a place that fits
    /// confidently replaces the suspect one, else tracking goes on as it was.
    fn search_while_suspect(&mut self, plan: &Floorplan, scan: &PreparedScan, result: StepResult) -> StepResult {
        if !self.tracking.global_search {
            return result;
        }
        let before = self.clone();
        let started = Instant::now();
        tracing::info!("{} suspect scans in a row: searching the plan", self.suspect_in_row);
        let search_scan = SearchScan::new(scan, &level_from_lidar(&result.map_from_lidar));
        let levels = [(SearchKind::Global, vec![SearchWindow::GLOBAL])];
        match self.search_levels(plan, scan, &search_scan, &levels, started, Some(&result.map_from_lidar)) {
            // Only places elsewhere: if the suspect place fits about as well as what else was
            // found, its lookalikes are no news.
            Ok(found)
                if !self.hypotheses.iter().any(|h| same_pose(&h.map_from_lidar, &result.map_from_lidar))
                    && (matches!(found.health.state, TrackingState::Tracking | TrackingState::Weak)
                        || found.health.inlier_share > result.health.inlier_share) =>
            {
                found
            }
            _ => {
                *self = before;
                result
            }
        }
    }

    /// ICP from the prediction failed: the robot turned or sped up more than the motion model
    /// foresaw. Re-seed it from a search in a small window around the prediction (as
    /// Cartographer runs a correlative match before refining), and take the best good fit.
    fn refit_by_search(&self, plan: &Floorplan, scan: &PreparedScan, prediction: &Isometry3<f64>) -> Option<Fit> {
        let walls = plan.walls.as_ref()?;
        let yaw = prediction.rotation.euler_angles().2;
        let search_scan = SearchScan::new(scan, &level_from_lidar(prediction));
        let window = SearchWindow {
            center_xy: Point2::new(prediction.translation.x, prediction.translation.y),
            radius_m: REFIT_RADIUS_M,
            yaw_rad: yaw,
            yaw_half_range_rad: REFIT_YAW_RAD,
        };
        // A fit with a weak direction keeps the candidate's grid cell along it: a guess, not a
        // re-seed (office, 9,000 scans: a turn in a corridor re-seeded 0.7 m off and tracked on
        // from there, one scan unnoticed).
        search(walls, &search_scan, &window, 3, 0.1)
            .iter()
            .map(|c| {
                let start = candidate_pose(walls, &search_scan, c, prediction.translation.z);
                let fit = self.fit(plan, scan, &start);
                // A re-seed tilted off the floor is a wrong place that fits (a weak network's
                // office drive: 12 degrees, 0.6 m off, taken as `tracking`).
                Fit { tilt_from_floor_rad: self.tilt_from_floor(&fit.icp.map_from_lidar), ..fit }
            })
            .filter(|fit| {
                self.is_good(fit)
                    && self.odometry_allows(fit)
                    && weak_direction(&fit.icp.constraint, &self.icp).is_none()
            })
            .max_by(|a, b| a.inlier_share.total_cmp(&b.inlier_share))
    }

    /// Registers the scan from `prior` and scores the fit.
    fn fit(&self, plan: &Floorplan, scan: &PreparedScan, prior: &Isometry3<f64>) -> Fit {
        let icp = register(&plan.index, scan, &self.on_floor(plan, prior), &self.icp);
        self.score(plan, scan, icp)
    }

    /// [`Localiser::fit`] from a hypothesis's prediction. Once the LiDAR's height over the floor
    /// is known, a fit in six DOF that leaves it (lifts or sinks the LiDAR by more than
    /// `OFF_FLOOR_M`) and is not confident, or that tilts the LiDAR away from the floor in a
    /// segmented scan ([`Fit::tilted`]), is redone in x, y and yaw from the floor: a robot does
    /// not fly, and clutter pulled ICP there (a building site's slab: 0.8 m down in one scan,
    /// unnoticed; an office drive with a weak network: tilted 12 degrees, 0.6 m off). A
    /// confident fit off the floor's height is kept: without segmentation ICP among desks sinks
    /// the LiDAR so that desk tops lie on the floor and still fits well, while redone on the
    /// floor it turns suspect, and the searches that follow chose lookalike rooms (3,000 office
    /// scans: 150 unnoticed). Only tracking fits: a search's candidates that leave the floor
    /// are wrong places, and refitted on the floor they would linger as lookalikes (a tilted
    /// re-seed around the prediction is dropped, [`Localiser::refit_by_search`]).
    fn fit_from_prediction(&self, plan: &Floorplan, scan: &PreparedScan, prediction: &Isometry3<f64>) -> Fit {
        let on_floor = self.on_floor(plan, prediction);
        let icp = register(&plan.index, scan, &on_floor, &self.icp);
        let left_floor_m = icp.map_from_lidar.translation.z - on_floor.translation.z;
        let fit = Fit { tilt_from_floor_rad: self.tilt_from_floor(&icp.map_from_lidar), ..self.score(plan, scan, icp) };
        if self.icp.dof == Dof::Three {
            return fit;
        }
        // A fit off the floor's height may still be right where the height was misjudged, so a
        // confident one stands; a tilted one is bad ([`Localiser::grade`]) and redone.
        let off_floor =
            self.mount_height_m().is_some() && left_floor_m.abs() > OFF_FLOOR_M && self.grade(&fit) != Grade::Confident;
        if !fit.tilted() && !off_floor {
            return fit;
        }
        tracing::debug!(
            "the fit left the floor by {left_floor_m:.2} m and {:.1} deg: refitting in x, y and yaw",
            fit.tilt_from_floor_rad.unwrap_or(0.0).to_degrees()
        );
        self.fit_level(plan, scan, prediction)
    }

    /// The scan registered in x, y and yaw only from `pose` stood on the floor: at the floor's
    /// height and tilt once its height is known, before that at `pose`'s height and the tilt
    /// last measured.
    fn fit_level(&self, plan: &Floorplan, scan: &PreparedScan, pose: &Isometry3<f64>) -> Fit {
        let start = match (self.floor, self.measured_level) {
            (None, Some(level_from_lidar)) => {
                let heading = (pose.rotation * level_from_lidar.inverse()).euler_angles().2;
                Isometry3::from_parts(
                    pose.translation,
                    UnitQuaternion::from_euler_angles(0.0, 0.0, heading) * level_from_lidar,
                )
            }
            _ => self.on_floor(plan, pose),
        };
        let icp = register(&plan.index, scan, &start, &IcpConfig { dof: Dof::Three, ..self.icp.clone() });
        self.score(plan, scan, icp)
    }

    /// How far `map_from_lidar` tilts the LiDAR from the floor measured in the scans (the
    /// map's up in the LiDAR's frame against the floor's normal), where the robot stands on it
    /// and the scan was segmented. Without segmentation clutter tilts right fits as well: in an
    /// office with desks the re-seeds that found a robot again were tilted more than
    /// `MAX_TILT_FROM_FLOOR_RAD` (BENCHMARKS, "A fit tilted off the floor").
    fn tilt_from_floor(&self, map_from_lidar: &Isometry3<f64>) -> Option<f64> {
        if !self.scan_segmented || !self.uses_floor() {
            return None;
        }
        let up = nalgebra::Vector3::z();
        let level_from_lidar = self.floor.map(|floor| floor.level_from_lidar).or(self.measured_level)?;
        Some((map_from_lidar.rotation.inverse() * up).angle(&(level_from_lidar.inverse() * up)))
    }

    fn score(&self, plan: &Floorplan, scan: &PreparedScan, icp: IcpResult) -> Fit {
        let inlier_share = inlier_share(plan, scan, &icp.map_from_lidar, self.tracking.inlier_distance_m);
        let see_through_share = see_through_share(plan, scan, &icp.map_from_lidar);
        Fit { icp, inlier_share, see_through_share, tilt_from_floor_rad: None, ran_off_odometry: false }
    }

    /// Whether a fit is good enough to track on.
    fn is_good(&self, fit: &Fit) -> bool {
        self.grade(fit) != Grade::Bad
    }

    /// How far to trust a fit. A fit whose share sags below the confident level is tracked on
    /// but flagged (a slow slide off the plan shows first as a sag); ICP's pose-jump test is
    /// overruled by a confident share (a sharp turn the motion model did not expect).
    fn grade(&self, fit: &Fit) -> Grade {
        if fit.tilted() || fit.ran_off_odometry {
            return Grade::Bad;
        }
        let jumped = matches!(fit.icp.failure, Some(IcpFailure::PoseJump { .. }));
        // A NaN share (an empty scan) is bad too.
        let enough_inliers = fit.inlier_share >= self.tracking.min_inlier_share;
        if !(fit.converged() || jumped) || !enough_inliers {
            return Grade::Bad;
        }
        let Some(median) = self.recent_median_share() else {
            return if jumped { Grade::Bad } else { Grade::Confident };
        };
        if fit.inlier_share < self.tracking.min_inlier_share_of_recent * median {
            Grade::Bad
        } else if fit.inlier_share < self.tracking.confident_inlier_share_of_recent * median {
            if jumped { Grade::Bad } else { Grade::Doubtful }
        } else {
            Grade::Confident
        }
    }

    /// Whether `pose` is beyond the odometry's window around every pose it carried to this
    /// scan (the anchors: the hypotheses of the last good scan): farther than `ODOMETRY_WINDOW_M`
    /// plus the drift since in x-y, or than the odometry's yaw slack in yaw. The initial pose
    /// given for the first scan is such a window too, until a scan fits: an operator's pose is
    /// known as well as the odometry's (a paper office started from its true pose, whose first
    /// scan ICP could not fit, took a place 5.9 m off from the plan-wide search and tracked it
    /// for 60 scans unnoticed). False without odometry or an initial pose.
    fn beyond_odometry(&self, pose: &Isometry3<f64>) -> bool {
        let starting = self.previous.is_none() && self.initial_map_from_lidar.is_some();
        let carried = self.odometry_since_good_m.filter(|_| self.previous_odometry.is_some());
        let Some(distance_m) = carried.or(starting.then_some(0.0)) else {
            return false;
        };
        let radius_m = ODOMETRY_WINDOW_M + self.recovery_slack_m;
        let yaw_rad = ODOMETRY_YAW_SLACK_RAD + ODOMETRY_YAW_DRIFT_RAD_PER_M * distance_m;
        let yaw = pose.rotation.euler_angles().2;
        !self.anchors.is_empty()
            && !self.anchors.iter().any(|anchor| {
                let xy_m = (anchor.translation.vector.xy() - pose.translation.vector.xy()).norm();
                let yaw_off = normalise_angle(yaw - anchor.rotation.euler_angles().2);
                xy_m <= radius_m && yaw_off.abs() <= yaw_rad
            })
    }

    /// A place the odometry contradicts ([`Localiser::beyond_odometry`]) is taken only when it
    /// fits confidently: a robot carried off (kidnapped) fits its true place as well as it fitted
    /// before, while a lookalike that fits passably does not outweigh the wheels (an office at
    /// `paper`: where the scan disagreed with the plan, the true place fitted at 0.35 and places
    /// 1.6 m off at 0.52, and the robot took them). Waiting a second of bad scans before such a
    /// place may be taken was tried and dropped: the counts of suspect and lost scans it went by
    /// ran on across a recovery, and a paper office drive lost itself for 48 scans unnoticed.
    fn odometry_allows(&self, fit: &Fit) -> bool {
        !self.beyond_odometry(&fit.icp.map_from_lidar) || self.grade(fit) == Grade::Confident
    }

    fn uses_floor(&self) -> bool {
        self.tracking.floor_from_scan || self.icp.dof == Dof::Three
    }

    /// The LiDAR's height over the floor, once known: the median of the floor heights measured
    /// in scans whose fit (tracked, not suspect) put the LiDAR at that height over the plan's
    /// floor. A measurement alone is not enough: among desks at the start of a drive the lowest
    /// level surface in view is a desk top (office kidnap test: fitted at the desks' height, 61
    /// scans unnoticed), and the plan tells the two apart.
    fn mount_height_m(&self) -> Option<f64> {
        (self.agreed_heights.len() >= MOUNT_AGREEING_SCANS).then(|| upper_median(&self.agreed_heights))
    }

    /// Whether this scan's fit agrees with its floor measurement ([`Localiser::mount_height_m`]).
    fn check_floor_agreement(&mut self, plan: &Floorplan, measured: &FloorUnder, result: &StepResult) {
        let Some(walls) = &plan.walls else { return };
        if !matches!(result.health.state, TrackingState::Tracking | TrackingState::Weak | TrackingState::Ambiguous) {
            return;
        }
        let fitted_m = result.map_from_lidar.translation.z - walls.floor_surface_z_m;
        if (fitted_m - measured.height_m).abs() < FLOOR_HEIGHT_TOLERANCE_M {
            push_to_window(&mut self.agreed_heights, measured.height_m, MOUNT_HEIGHT_SCANS);
        }
    }

    /// Takes one scan's floor measurement. The LiDAR rides at its mount's height, so the
    /// height is that ([`Localiser::mount_height_m`]), or with [`Dof::Three`] (where no fit can
    /// tell) until it is known the median of the last `FLOOR_SCANS` measurements. A measurement
    /// far from it (desk tops where the floor is hidden) leaves the tilt as it was. A scan that
    /// shows no floor changes nothing.
    fn update_floor(&mut self, measured: Option<FloorUnder>) {
        let Some(measured) = measured else {
            tracing::debug!("no floor seen");
            return;
        };
        tracing::debug!("floor {:.3} m below, {} returns", measured.height_m, measured.points);
        push_to_window(&mut self.floor_heights, measured.height_m, FLOOR_SCANS);
        // A plane well off the usual height (a ramp, a stray surface) does not give the tilt.
        if (measured.height_m - upper_median(&self.floor_heights)).abs() <= FLOOR_HEIGHT_TOLERANCE_M {
            self.measured_level = Some(measured.level_from_lidar);
        }
        let height_m = match self.mount_height_m() {
            Some(height_m) => height_m,
            None if self.icp.dof == Dof::Three => upper_median(&self.floor_heights),
            None => {
                self.floor = None;
                return;
            }
        };
        let level_from_lidar = match self.floor {
            Some(floor) if (measured.height_m - height_m).abs() > FLOOR_HEIGHT_TOLERANCE_M => floor.level_from_lidar,
            _ => measured.level_from_lidar,
        };
        self.floor = Some(FloorUnder { height_m, level_from_lidar, ..measured });
    }

    /// `pose` with its height and tilt from the floor under the robot (the plan's floor: one
    /// storey a plan), where the floor is measured; its x, y and heading are kept. ICP then
    /// refines all six degrees of freedom, or (with [`Dof::Three`]) x, y and yaw only.
    fn on_floor(&self, plan: &Floorplan, pose: &Isometry3<f64>) -> Isometry3<f64> {
        let (true, Some(floor), Some(walls)) = (self.uses_floor(), &self.floor, &plan.walls) else {
            return *pose;
        };
        // map_from_lidar = heading * level_from_lidar.
        let heading = (pose.rotation * floor.level_from_lidar.inverse()).euler_angles().2;
        let t = pose.translation.vector;
        Isometry3::from_parts(
            Translation3::new(t.x, t.y, walls.floor_surface_z_m + floor.height_m),
            UnitQuaternion::from_euler_angles(0.0, 0.0, heading) * floor.level_from_lidar,
        )
    }

    fn recent_median_share(&self) -> Option<f64> {
        if self.recent_inlier_shares.len() < 5 {
            return None;
        }
        Some(upper_median(&self.recent_inlier_shares))
    }

    /// Takes the good hypotheses of this scan (each with its fit): scores them against the best,
    /// drops those that trail too far, merges those that meet, and gives the best one's pose.
    fn take(
        &mut self,
        mut good: Vec<(Hypothesis, Fit)>,
        coasting: Vec<Hypothesis>,
        relocalisation: Option<Relocalisation>,
        scan: &PreparedScan,
    ) -> StepResult {
        // Only well-constrained fits are compared: along a weak direction every hypothesis sits
        // at its motion model's guess, and the share tells how good the guess was, not the place.
        let constrained = |fit: &Fit| weak_direction(&fit.icp.constraint, &self.icp).is_none();
        let best_share =
            good.iter().filter(|(_, fit)| constrained(fit)).map(|(_, fit)| fit.inlier_share).reduce(f64::max);
        for (h, fit) in &mut good {
            if let Some(best_share) = best_share.filter(|_| constrained(fit)) {
                h.deficit += best_share - fit.inlier_share;
            }
        }
        good.retain(|(h, _)| h.deficit <= MAX_HYPOTHESIS_DEFICIT);
        good.sort_by(|a, b| a.0.deficit.total_cmp(&b.0.deficit));
        let mut kept: Vec<(Hypothesis, Fit)> = Vec::new();
        for (h, fit) in good {
            if !kept.iter().any(|k| same_place(&k.0, &h)) {
                kept.push((h, fit));
            }
        }
        let (best, fit) = kept[0].clone();
        if kept.len() > 1 {
            tracing::debug!(
                "{} hypotheses: {:?}",
                kept.len(),
                kept.iter()
                    .map(|(h, f)| (
                        h.map_from_lidar.translation.x,
                        h.map_from_lidar.translation.y,
                        f.inlier_share,
                        h.deficit
                    ))
                    .collect::<Vec<_>>()
            );
        } else if self.hypotheses.len() > 1 {
            tracing::info!("one hypothesis left of {}", self.hypotheses.len());
        }
        let mut hypotheses: Vec<Hypothesis> = kept.into_iter().map(|(h, _)| h).collect();
        for h in coasting {
            if h.deficit <= MAX_HYPOTHESIS_DEFICIT && !hypotheses.iter().any(|k| same_place(k, &h)) {
                hypotheses.push(h);
            }
        }
        let ambiguous = hypotheses.len() > 1;
        self.hypotheses = hypotheses;
        self.anchors = self.hypotheses.iter().map(|h| h.map_from_lidar).collect();
        self.last_velocity = best.velocity;
        self.previous = Some(best.map_from_lidar);
        self.last_good = Some(best.map_from_lidar);
        self.scans_since_good = 0;
        self.recovery_slack_m = 0.0;
        self.odometry_since_good_m = Some(0.0);
        (self.global_searches_failed, self.scans_to_next_global) = (0, 0);
        self.bad_in_row = 0;
        let confident = self.grade(&fit) == Grade::Confident;
        if !ambiguous && confident {
            push_to_window(&mut self.recent_inlier_shares, fit.inlier_share, RECENT_SCANS);
        }
        let state = if ambiguous {
            TrackingState::Ambiguous
        } else if !confident {
            TrackingState::Suspect
        } else if weak_direction(&fit.icp.constraint, &self.icp).is_some() {
            TrackingState::Weak
        } else {
            TrackingState::Tracking
        };
        StepResult {
            map_from_lidar: best.map_from_lidar,
            health: health_of(&fit, state, relocalisation, &self.icp),
            icp_iterations: fit.icp.iterations,
            failure: fit.icp.failure,
            points_registered: scan.points_lidar.len(),
        }
    }

    /// Carries the anchors to this scan by the odometry's motion since the last one and widens
    /// the windows around them by what that motion may have drifted; without odometry the
    /// anchors stay and the windows widen by how far the robot may have moved in a scan.
    fn carry_anchors(&mut self, odometry_motion: Option<&Isometry3<f64>>) {
        match odometry_motion {
            Some(motion) => {
                for anchor in &mut self.anchors {
                    *anchor = predict(anchor, motion);
                }
                let distance_m = motion.translation.vector.norm();
                self.recovery_slack_m += self.tracking.recovery_growth_share_of_odometry * distance_m;
                self.odometry_since_good_m = self.odometry_since_good_m.map(|d| d + distance_m);
            }
            None => {
                self.recovery_slack_m += self.tracking.recovery_growth_m_per_scan;
                self.odometry_since_good_m = None;
            }
        }
    }

    /// Searches for the robot: windows around the last good pose (if any), then the plan (at
    /// the first lost scan, then backing off). Every candidate that fits about as well as the
    /// best becomes a hypothesis.
    fn recover(
        &mut self,
        plan: &Floorplan,
        scan: &PreparedScan,
        first: SearchKind,
    ) -> Result<StepResult, TrackingError> {
        let started = Instant::now();
        let Some(walls) = &plan.walls else {
            return match self.previous.or(self.initial_map_from_lidar) {
                // No map to search: keep predicting, lost.
                Some(previous) => Ok(self.stay_lost(previous, scan, None)),
                None => Err(TrackingError::NothingToSearch),
            };
        };
        // The scan levelled with the last known roll and pitch (a robot on a floor).
        let level = self.last_good.map_or(UnitQuaternion::identity(), |pose| level_from_lidar(&pose));
        let search_scan = SearchScan::new(scan, &level);
        let fallback_z = self.last_good.map_or(walls.floor_z_m + 1.0, |p| p.translation.z);
        // Widening levels of windows, one window per anchor, then the whole plan. A window
        // stops widening at MAX_LOCAL_RADIUS_M: beyond, it costs what the plan-wide search costs.
        let mut levels: Vec<(SearchKind, Vec<SearchWindow>)> = Vec::new();
        let local_kind = if first == SearchKind::Initial { first } else { SearchKind::Local };
        for (radius, yaw_deg) in self.tracking.recovery_radii_m.iter().zip(&self.tracking.recovery_yaw_deg) {
            // Odometry keeps the heading to a few degrees: the windows search near it, and
            // widen in yaw as in x-y with the distance driven (a window of every heading costs
            // as many searches as it has yaw steps, some 900).
            let yaw_half_range_rad = match self.odometry_since_good_m {
                Some(distance_m) => {
                    yaw_deg.to_radians().min(ODOMETRY_YAW_SLACK_RAD + ODOMETRY_YAW_DRIFT_RAD_PER_M * distance_m)
                }
                None => yaw_deg.to_radians(),
            };
            let windows = self
                .anchors
                .iter()
                .map(|anchor| SearchWindow {
                    center_xy: Point2::new(anchor.translation.x, anchor.translation.y),
                    radius_m: (radius + self.recovery_slack_m).min(MAX_LOCAL_RADIUS_M.max(*radius)),
                    yaw_rad: anchor.rotation.euler_angles().2,
                    yaw_half_range_rad,
                })
                .collect();
            levels.push((local_kind, windows));
        }
        // The plan-wide search backs off while it finds nothing: 1, 3, 7, ... scans apart.
        let global = self.tracking.global_search && self.scans_to_next_global == 0;
        if global {
            levels.push((SearchKind::Global, vec![SearchWindow::GLOBAL]));
        } else {
            self.scans_to_next_global = self.scans_to_next_global.saturating_sub(1);
        }
        let checked = match self.search_levels(plan, scan, &search_scan, &levels, started, None) {
            Ok(found) => return Ok(found),
            Err(checked) => checked,
        };
        let ms = started.elapsed().as_secs_f64() * 1e3;
        let kind = if global { SearchKind::Global } else { local_kind };
        if global {
            self.global_searches_failed += 1;
            let doubling = (1usize << self.global_searches_failed.min(20)) - 1;
            self.scans_to_next_global = doubling.min(self.tracking.max_global_search_interval_scans);
            tracing::info!(
                "not found: {} candidates checked in {ms:.0} ms, the plan searched; searching it again in {} scans",
                checked,
                self.scans_to_next_global
            );
        } else {
            tracing::debug!("not found near the last pose: {checked} candidates checked in {ms:.0} ms");
        }
        if self.scans_since_good > 0 && self.scans_since_good.is_multiple_of(LOST_REMINDER_SCANS) {
            tracing::warn!("still lost, {} scans since the last good one", self.scans_since_good);
        }
        let relocalisation = Relocalisation { kind, found: false, ms, candidates_checked: checked };
        // With odometry the best anchor is where the robot went since its last good scan.
        let carried = self.anchors.first().copied().filter(|_| self.previous_odometry.is_some());
        let guess = carried.or(self.previous).or(self.last_good).unwrap_or_else(|| {
            Isometry3::from_parts(Translation3::new(0.0, 0.0, fallback_z), UnitQuaternion::identity())
        });
        Ok(self.stay_lost(guess, scan, Some(relocalisation)))
    }

    /// Searches every window and checks the candidates by ICP; every candidate that fits about as
    /// well as the best becomes a hypothesis. All levels, nearest first, are searched: after a
    /// loss a window near the last pose may hold a repeated room that fits as well as the true
    /// place far away, and only the drive that follows tells them apart. `Err`: none fits, with
    /// the number of candidates checked. `tracked`: the pose tracked to this scan, if any,
    /// competes with the candidates (refitted from itself): a search around it need not start a
    /// candidate near enough to find it again, and the tracked place then vanished from the
    /// hypotheses unflagged (an office at `paper`: tracked at 0.63 inliers, replaced by a place
    /// 0.16 m off at 0.76 that was lost five scans later; kept, the two are `ambiguous`).
    fn search_levels(
        &mut self,
        plan: &Floorplan,
        scan: &PreparedScan,
        search_scan: &SearchScan,
        levels: &[(SearchKind, Vec<SearchWindow>)],
        started: Instant,
        tracked: Option<&Isometry3<f64>>,
    ) -> Result<StepResult, usize> {
        let Some(walls) = plan.walls.as_ref() else { return Err(0) };
        let fallback_z = self.last_good.map_or(walls.floor_z_m + 1.0, |p| p.translation.z);
        // The robot keeps moving as it did (in its own frame) while it is searched for.
        let velocity = self.last_velocity;
        let mut candidates: Vec<(SearchKind, Candidate)> = Vec::new();
        // One search per level: the windows around every hypothesis share its candidates.
        for (kind, windows) in levels {
            for c in search_windows(walls, search_scan, windows, self.tracking.search_candidates, 0.1) {
                // Levels overlap (the plan's holds the others): ICP from one start once.
                if !candidates.iter().any(|(_, seen)| same_start(seen, &c)) {
                    candidates.push((*kind, c));
                }
            }
        }
        let checked = candidates.len();
        // Check every candidate by ICP: the best search score need not be the best 3D fit
        // (clutter, doors), and repeated rooms score alike.
        let starts: Vec<Isometry3<f64>> =
            candidates.iter().map(|(_, c)| candidate_pose(walls, search_scan, c, fallback_z)).collect();
        let mut fits: Vec<Fit> = starts.par_iter().map(|start| self.fit(plan, scan, start)).collect();
        let tracked_fit = tracked.map(|pose| self.fit(plan, scan, pose));
        for ((kind, c), fit) in candidates.iter().zip(&fits) {
            let p = fit.icp.map_from_lidar.translation;
            tracing::debug!(
                "{kind:?} candidate ({:.2}, {:.2}, {:.1} deg) score {:.3} -> ICP ({:.2}, {:.2}) inliers {:.3} through {:.3} {:?}",
                c.xy.x,
                c.xy.y,
                c.yaw_rad.to_degrees(),
                c.score,
                p.x,
                p.y,
                fit.inlier_share,
                fit.see_through_share,
                fit.icp.failure
            );
        }
        let mut kinds: Vec<SearchKind> = candidates.iter().map(|(kind, _)| *kind).collect();
        if let Some(fit) = tracked_fit {
            tracing::debug!("tracked pose: inliers {:.3} through {:.3}", fit.inlier_share, fit.see_through_share);
            kinds.push(levels.first().map_or(SearchKind::Local, |(kind, _)| *kind));
            fits.push(fit);
        }
        let good: Vec<(SearchKind, Fit)> =
            kinds.into_iter().zip(fits).filter(|(_, fit)| self.is_good(fit) && self.odometry_allows(fit)).collect();
        let good = odometry_wins_ties(good, |fit| self.beyond_odometry(&fit.icp.map_from_lidar));
        let Some((kind, best)) = good.iter().max_by(|a, b| a.1.inlier_share.total_cmp(&b.1.inlier_share)) else {
            return Err(checked);
        };
        let (kind, best_share) = (*kind, best.inlier_share);
        let hypotheses: Vec<(Hypothesis, Fit)> = good
            .into_iter()
            .filter(|(_, fit)| fit.inlier_share >= best_share - HYPOTHESIS_MARGIN)
            .map(|(_, fit)| {
                let h = Hypothesis { map_from_lidar: fit.icp.map_from_lidar, velocity, deficit: 0.0, coasting: false };
                (h, fit)
            })
            .collect();
        let ms = started.elapsed().as_secs_f64() * 1e3;
        let relocalisation = Relocalisation { kind, found: true, ms, candidates_checked: checked };
        tracing::info!(
            "found by the {kind:?} search in {ms:.0} ms (inlier share {best_share:.2}, {} hypotheses of {checked} candidates)",
            hypotheses.len()
        );
        Ok(self.take(hypotheses, Vec::new(), Some(relocalisation), scan))
    }

    fn stay_lost(
        &mut self,
        guess: Isometry3<f64>,
        scan: &PreparedScan,
        relocalisation: Option<Relocalisation>,
    ) -> StepResult {
        self.hypotheses.clear();
        self.scans_since_good += 1;
        self.previous = Some(guess);
        StepResult {
            map_from_lidar: guess,
            health: ScanHealth {
                state: TrackingState::Lost,
                inlier_share: 0.0,
                see_through_share: 0.0,
                rms_residual_m: f64::NAN,
                constraint: [0.0; 3],
                weak_direction_xy: None,
                relocalisation,
                lost_declared: false,
            },
            icp_iterations: 0,
            failure: None,
            points_registered: scan.points_lidar.len(),
        }
    }
}

/// The odometry wins ties: where a place it allows fits (`beyond` false), one it contradicts
/// must fit better by more than `HYPOTHESIS_MARGIN` to stay. A building site's bays repeat: a
/// place 7 m off fitted as well as the true one for a hundred scans, and the robot followed it.
fn odometry_wins_ties<K>(fits: Vec<(K, Fit)>, beyond: impl Fn(&Fit) -> bool) -> Vec<(K, Fit)> {
    let beyond: Vec<bool> = fits.iter().map(|(_, fit)| beyond(fit)).collect();
    let within = fits.iter().zip(&beyond).filter(|(_, b)| !**b).map(|((_, fit), _)| fit.inlier_share);
    let Some(best_within) = within.reduce(f64::max) else { return fits };
    fits.into_iter()
        .zip(beyond)
        .filter(|((_, fit), beyond)| !beyond || fit.inlier_share > best_within + HYPOTHESIS_MARGIN)
        .map(|(fit, _)| fit)
        .collect()
}

/// Appends `value` to a window of the last `capacity` values.
fn push_to_window(window: &mut VecDeque<f64>, value: f64, capacity: usize) {
    if window.len() == capacity {
        window.pop_front();
    }
    window.push_back(value);
}

/// The middle of a non-empty window of values (the upper one of the middle two).
fn upper_median(values: &VecDeque<f64>) -> f64 {
    let mut sorted: Vec<f64> = values.iter().copied().collect();
    sorted.sort_by(f64::total_cmp);
    sorted[sorted.len() / 2]
}

/// The share of `scan`'s points within `inlier_distance_m` of the plan at `map_from_lidar`.
pub fn inlier_share(
    plan: &Floorplan,
    scan: &PreparedScan,
    map_from_lidar: &Isometry3<f64>,
    inlier_distance_m: f64,
) -> f64 {
    if scan.points_lidar.is_empty() {
        return 0.0;
    }
    let inliers = scan
        .points_lidar
        .par_iter()
        .filter(|p| plan.index.closest_point_within(&(map_from_lidar * *p), inlier_distance_m).is_some())
        .count();
    inliers as f64 / scan.points_lidar.len() as f64
}

/// Sampled scan points tested by [`see_through_share`].
const SEE_THROUGH_RAYS: usize = 256;

/// A point this far behind the first plan surface on its ray is seen through it, metres.
const SEE_THROUGH_MARGIN_M: f64 = 0.3;

/// The share of the scan's points (a sample) that lie more than `SEE_THROUGH_MARGIN_M` behind
/// the first plan surface on the ray from the sensor: a LiDAR cannot see through walls, so a
/// pose that puts many returns behind them is suspicious. Reported in the health, not used to
/// judge: in the generated building sites the true pose sees through unbuilt walls as much as
/// a wrong one does, and rejecting search candidates on it lost the true pose there (measured,
/// BENCHMARKS.md). Glass and open doors the plan draws closed are seen through too: ranking
/// places by inlier share less see-through share lost a paper office's start, whose true place
/// saw through 0.78 of its rays (BENCHMARKS.md, "The odometry as a prior").
pub fn see_through_share(plan: &Floorplan, scan: &PreparedScan, map_from_lidar: &Isometry3<f64>) -> f64 {
    let origin = Point3::from(map_from_lidar.translation.vector);
    let stride = scan.points_lidar.len().div_ceil(SEE_THROUGH_RAYS).max(1);
    let (mut tested, mut through) = (0usize, 0usize);
    for p in scan.points_lidar.iter().step_by(stride) {
        let ray = map_from_lidar.rotation * p.coords;
        let range = ray.norm();
        if range < 2.0 * SEE_THROUGH_MARGIN_M {
            continue;
        }
        tested += 1;
        through += usize::from(plan.index.cast_ray(&origin, &(ray / range), range - SEE_THROUGH_MARGIN_M).is_some());
    }
    if tested == 0 { 0.0 } else { through as f64 / tested as f64 }
}

/// The horizontal direction a registration barely constrains, if any.
fn weak_direction(constraint: &Constraint, icp: &IcpConfig) -> Option<[f64; 2]> {
    constraint.weak_horizontal(icp.min_direction_weight)
}

fn health_of(fit: &Fit, state: TrackingState, relocalisation: Option<Relocalisation>, icp: &IcpConfig) -> ScanHealth {
    ScanHealth {
        state,
        inlier_share: fit.inlier_share,
        see_through_share: fit.see_through_share,
        rms_residual_m: fit.icp.rms_residual_m,
        constraint: fit.icp.constraint.weights,
        weak_direction_xy: weak_direction(&fit.icp.constraint, icp),
        relocalisation,
        lost_declared: false,
    }
}

/// The roll and pitch of `map_from_lidar`: what levels its scan for the search.
fn level_from_lidar(map_from_lidar: &Isometry3<f64>) -> UnitQuaternion<f64> {
    let (roll, pitch, _) = map_from_lidar.rotation.euler_angles();
    UnitQuaternion::from_euler_angles(roll, pitch, 0.0)
}

/// Two hypotheses of one place (closer than `SAME_HYPOTHESIS_M` and `SAME_HYPOTHESIS_RAD`).
fn same_place(a: &Hypothesis, b: &Hypothesis) -> bool {
    same_pose(&a.map_from_lidar, &b.map_from_lidar)
}

fn same_pose(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
    let d = relative(a, b);
    d.translation.vector.norm() < SAME_HYPOTHESIS_M && d.rotation.angle() < SAME_HYPOTHESIS_RAD
}

/// The pose after `motion` from `last`, for a robot on a floor: x, y and heading move, height,
/// roll and pitch stay as they were. Where the floor is barely seen ICP holds the height at
/// the prediction, and a velocity in z would carry one scan's error on and on (office seed 106:
/// 0.24 m a scan, until the true hypothesis lost to its mirror image).
fn predict(last: &Isometry3<f64>, motion: &Isometry3<f64>) -> Isometry3<f64> {
    let moved = compose(last, motion);
    let (roll, pitch, _) = last.rotation.euler_angles();
    let (_, _, yaw) = moved.rotation.euler_angles();
    let xy = moved.translation.vector.xy();
    Isometry3::from_parts(
        Translation3::new(xy.x, xy.y, last.translation.z),
        UnitQuaternion::from_euler_angles(roll, pitch, yaw),
    )
}

/// `previous_from_current` cut to the motion model's limits over `period_s`.
fn limit_motion(motion: &Isometry3<f64>, tracking: &TrackingConfig, period_s: f64) -> Isometry3<f64> {
    let max_m = tracking.max_speed_mps * period_s;
    let max_rad = tracking.max_turn_rate_deg_s.to_radians() * period_s;
    let t = motion.translation.vector;
    let translation = if t.norm() > max_m { t * (max_m / t.norm()) } else { t };
    let rotation = match motion.rotation.axis_angle() {
        Some((axis, angle)) if angle > max_rad => UnitQuaternion::from_axis_angle(&axis, max_rad),
        _ => motion.rotation,
    };
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// `motion` carried on for `times` its duration (a fraction shortens it): the translation and
/// the rotation angle scaled alike.
fn scale_motion(motion: &Isometry3<f64>, times: f64) -> Isometry3<f64> {
    if times == 1.0 {
        return *motion;
    }
    Isometry3::from_parts(
        Translation3::from(motion.translation.vector * times),
        UnitQuaternion::from_scaled_axis(motion.rotation.scaled_axis() * times),
    )
}

/// A pose as `tracking.initial_pose` takes it, `[x_m, y_m, z_m, yaw_deg]` (roll and pitch
/// dropped): the inverse of [`pose_from_xyz_yaw`] for a level pose.
pub fn xyz_yaw_of(pose: &Isometry3<f64>) -> [f64; 4] {
    let t = pose.translation.vector;
    [t.x, t.y, t.z, pose.rotation.euler_angles().2.to_degrees()]
}

/// `[x_m, y_m, z_m, yaw_deg]` as a level pose.
pub fn pose_from_xyz_yaw([x, y, z, yaw_deg]: [f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(0.0, 0.0, yaw_deg.to_radians()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::localise::icp::tests::{office_plan, scan_of};

    fn office() -> Floorplan {
        let id = planloc_protocol::FloorplanId::from_mesh_bytes(b"office");
        Floorplan::from_mesh("office.ply".as_ref(), id, office_plan().mesh().clone()).expect("an office plan")
    }

    const PERIOD_NS: u64 = 200_000_000;

    /// Scans that fit nowhere (the LiDAR sees nothing): the robot is lost from the first. The
    /// windows around the initial pose are searched at every scan, the whole plan at scans 0,
    /// 2, 6, 14, 30 and then every 17th (16 scans between), as the back-off says.
    #[test]
    fn a_lost_robot_searches_the_plan_less_and_less_often() {
        let plan = office();
        let start = pose_from_xyz_yaw([6.0, 7.0, 1.0, 20.0]);
        let mut localiser = Localiser::new(IcpConfig::default(), TrackingConfig::default(), Some(start));
        let mut plan_searched = Vec::new();
        for index in 0..70u64 {
            let step = localiser.step(&plan, index * PERIOD_NS, None, None, &[]).unwrap();
            assert_eq!(step.health.state, TrackingState::Lost, "scan {index}");
            let search = step.health.relocalisation.expect("a lost robot searches at every scan");
            assert!(!search.found);
            if search.kind == SearchKind::Global {
                plan_searched.push(index);
            }
        }
        assert_eq!(plan_searched, [0, 2, 6, 14, 30, 47, 64]);
    }

    /// In a segmented scan a fit that tilts the LiDAR away from the floor measured in the scan
    /// is bad however well it scores (a weak network's 1500-scan office drive: 12 degrees, 0.6
    /// m off, called `tracking`), and a level fit of the same scan is confident. Without
    /// segmentation the tilt is not judged.
    #[test]
    fn a_fit_tilted_off_the_measured_floor_is_bad() {
        let plan = office();
        let truth = pose_from_xyz_yaw([6.0, 7.0, 1.0, 20.0]);
        let raw = scan_of(&plan.index, &truth);
        let mut localiser = Localiser::new(IcpConfig::default(), TrackingConfig::default(), Some(truth));
        localiser.update_floor(measure_floor(&raw, &UnitQuaternion::identity()));
        assert!(localiser.measured_level.is_some(), "the floor is measured in the scan");
        let scan = prepare_scan(&raw, &IcpConfig::default());
        let tilted_start = Isometry3::from_parts(
            truth.translation,
            truth.rotation * UnitQuaternion::from_euler_angles(f64::to_radians(10.0), 0.0, 0.0),
        );
        assert_eq!(localiser.tilt_from_floor(&tilted_start), None, "an unsegmented scan's tilt is not judged");
        localiser.scan_segmented = true;
        // x, y and yaw only, so that ICP keeps each start's tilt.
        let three_dof = IcpConfig { dof: Dof::Three, ..IcpConfig::default() };
        let fit_from = |start: &Isometry3<f64>| {
            let icp = register(&plan.index, &scan, start, &three_dof);
            Fit {
                tilt_from_floor_rad: localiser.tilt_from_floor(&icp.map_from_lidar),
                ..localiser.score(&plan, &scan, icp)
            }
        };
        let level = fit_from(&truth);
        assert!(level.tilt_from_floor_rad.unwrap() < 0.01, "{:?}", level.tilt_from_floor_rad);
        assert_eq!(localiser.grade(&level), Grade::Confident);
        for (roll_deg, pitch_deg, bad) in [(4.0, 0.0, false), (8.0, 0.0, true), (0.0, -10.0, true)] {
            let tilt = UnitQuaternion::from_euler_angles(f64::to_radians(roll_deg), f64::to_radians(pitch_deg), 0.0);
            let tilted = fit_from(&Isometry3::from_parts(truth.translation, truth.rotation * tilt));
            assert_eq!(tilted.tilted(), bad, "roll {roll_deg}, pitch {pitch_deg}: {:?}", tilted.tilt_from_floor_rad);
            if bad {
                assert_eq!(localiser.grade(&tilted), Grade::Bad, "roll {roll_deg}, pitch {pitch_deg}");
            }
        }
    }

    /// The office, a pose in it, and fits made up from ICP's fit of that pose's scan: moved `dx_m`
    /// along x, with the inlier share given (and nothing seen through).
    fn fits_made_up_in_the_office() -> (Floorplan, Isometry3<f64>, impl Fn(f64, f64) -> Fit) {
        let plan = office();
        let start = pose_from_xyz_yaw([6.0, 7.0, 1.0, 20.0]);
        let scan = prepare_scan(&scan_of(&plan.index, &start), &IcpConfig::default());
        let icp = register(&plan.index, &scan, &start, &IcpConfig::default());
        let fit_at = move |dx_m: f64, inlier_share: f64| Fit {
            icp: IcpResult { map_from_lidar: Translation3::new(dx_m, 0.0, 0.0) * start, ..icp.clone() },
            inlier_share,
            see_through_share: 0.0,
            tilt_from_floor_rad: None,
            ran_off_odometry: false,
        };
        (plan, start, fit_at)
    }

    /// With odometry, a place beyond its window (0.5 m plus the drift) is taken only when it fits
    /// confidently; within the window a passable fit is enough; without odometry every place is
    /// judged by its fit alone.
    #[test]
    fn a_place_the_odometry_contradicts_needs_a_confident_fit() {
        let (plan, start, fit_at) = fits_made_up_in_the_office();
        for odometry in [Some(Isometry3::identity()), None] {
            let mut localiser = Localiser::new(IcpConfig::default(), TrackingConfig::default(), Some(start));
            let first = localiser.step(&plan, 0, odometry, Some(&scan_of(&plan.index, &start)), &[]).unwrap();
            assert_eq!(first.health.state, TrackingState::Tracking);
            localiser.recent_inlier_shares = std::iter::repeat_n(0.9, 10).collect();
            // 0.6 is doubtful against a recent median of 0.9 (0.54 to 0.765), 0.85 confident.
            let (near_passable, far_passable, far_confident) = (fit_at(0.3, 0.6), fit_at(2.0, 0.6), fit_at(2.0, 0.85));
            assert_eq!(localiser.grade(&far_passable), Grade::Doubtful);
            assert!(localiser.odometry_allows(&near_passable));
            assert_eq!(localiser.odometry_allows(&far_passable), odometry.is_none(), "odometry {odometry:?}");
            assert!(localiser.odometry_allows(&far_confident));
        }
    }

    /// Among a search's places, one the odometry contradicts stays only when it fits better than
    /// every place the odometry allows by more than the margin; with none allowed, all stay.
    #[test]
    fn the_odometry_wins_ties_between_places() {
        let (_, _, fit_at) = fits_made_up_in_the_office();
        // (beyond the odometry, inlier share); a place beyond is 100 m away.
        let kept = |places: &[(bool, f64)]| -> Vec<f64> {
            let fits =
                places.iter().map(|&(beyond, share)| ((), fit_at(if beyond { 100.0 } else { 0.0 }, share))).collect();
            let beyond = |fit: &Fit| fit.icp.map_from_lidar.translation.x > 50.0;
            odometry_wins_ties(fits, beyond).iter().map(|(_, fit)| fit.inlier_share).collect()
        };
        // A tie, and a lead within the margin: the odometry's place alone.
        assert_eq!(kept(&[(false, 0.6), (true, 0.6), (true, 0.7)]), vec![0.6]);
        // A clear lead stays beside it.
        assert_eq!(kept(&[(false, 0.6), (true, 0.8)]), vec![0.6, 0.8]);
        // Nothing the odometry allows: every place stays (the robot was carried off).
        assert_eq!(kept(&[(true, 0.6), (true, 0.7)]), vec![0.6, 0.7]);
    }

    /// A search around the tracked pose keeps it when no candidate starts near enough to find it
    /// again: here every candidate is a quarter turn off.
    #[test]
    fn a_search_keeps_the_tracked_pose_when_no_candidate_finds_it() {
        let plan = office();
        let truth = pose_from_xyz_yaw([6.0, 7.0, 1.0, 20.0]);
        let scan = prepare_scan(&scan_of(&plan.index, &truth), &IcpConfig::default());
        let mut localiser = Localiser::new(IcpConfig::default(), TrackingConfig::default(), Some(truth));
        localiser.step(&plan, 0, None, Some(&scan_of(&plan.index, &truth)), &[]).unwrap();
        let search_scan = SearchScan::new(&scan, &level_from_lidar(&truth));
        let window = SearchWindow {
            center_xy: Point2::new(truth.translation.x, truth.translation.y),
            radius_m: 0.3,
            yaw_rad: 110f64.to_radians(),
            yaw_half_range_rad: 5f64.to_radians(),
        };
        let levels = [(SearchKind::Local, vec![window])];
        let kept = localiser.search_levels(&plan, &scan, &search_scan, &levels, Instant::now(), Some(&truth));
        let kept = kept.expect("the tracked pose fits");
        let off_m = (kept.map_from_lidar.translation.vector - truth.translation.vector).xy().norm();
        assert!(off_m < 0.05, "the search gave a pose {off_m} m from the tracked one");
    }

    /// Lost with odometry, the robot's pose is the last good one carried along by the odometry
    /// (not frozen where it was lost), and it is found again around that pose when the scans
    /// fit again, with no plan-wide search.
    #[test]
    fn odometry_carries_a_lost_robot_and_its_search_along() {
        let plan = office();
        let start = pose_from_xyz_yaw([6.0, 7.0, 1.0, 20.0]);
        let tracking = TrackingConfig { global_search: false, ..TrackingConfig::default() };
        let mut localiser = Localiser::new(IcpConfig::default(), tracking, Some(start));
        let first = localiser.step(&plan, 0, Some(Isometry3::identity()), Some(&scan_of(&plan.index, &start)), &[]);
        assert_eq!(first.unwrap().health.state, TrackingState::Tracking);
        // The odometry goes 2 m forward and back again, seeing nothing on the way.
        let odometry_at = |i: u64| {
            let x = 0.25 * if i <= 8 { i as f64 } else { 16.0 - i as f64 };
            Isometry3::translation(x, 0.0, 0.0)
        };
        for i in 1..16u64 {
            let step = localiser.step(&plan, i * PERIOD_NS, Some(odometry_at(i)), None, &[]).unwrap();
            assert!(step.health.state.flagged(), "scan {i}");
            let carried = start * odometry_at(i);
            let off_m = (step.map_from_lidar.translation.vector - carried.translation.vector).norm();
            if step.health.state == TrackingState::Lost {
                assert!(off_m < 1e-9, "scan {i}: the lost pose is {off_m} m from the odometry's");
            }
        }
        let back =
            localiser.step(&plan, 16 * PERIOD_NS, Some(odometry_at(16)), Some(&scan_of(&plan.index, &start)), &[]);
        let back = back.unwrap();
        let search = back.health.relocalisation.expect("found by a search");
        assert!(search.found && search.kind == SearchKind::Local, "{search:?}");
        let off_m = (back.map_from_lidar.translation.vector - start.translation.vector).xy().norm();
        assert!(off_m < 0.05, "found {off_m} m from the truth in x-y ({:?})", back.map_from_lidar.translation);
    }
}
