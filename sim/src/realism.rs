//! How far a simulated world departs from an ideal one: the as-built building, glass and
//! mirrors, people walking, LiDAR and camera imperfections and calibration errors. Every effect
//! has its own knob in [`Effects`], and [`Realism`] names three presets of them.
//!
//! `easy` turns every effect off and gives, byte for byte, the worlds planloc generated before
//! realism levels existed. `paper` aims at what the paper met in real buildings (pseudolabel
//! mIoU 0.5-0.7, centimetre ICP errors); `hard` doubles most effects. Each effect draws from its
//! own seeded stream, so switching one on does not move the others.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A named preset of [`Effects`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Realism {
    /// Nothing departs from the ideal: walls within 4 cm of the plan, flat-shaded clutter, a
    /// perfect instantaneous LiDAR and perfect calibration.
    Easy,
    /// Real buildings as the paper met them.
    Paper,
    /// Worse than the paper's buildings.
    Hard,
}

impl Realism {
    pub const ALL: [Realism; 3] = [Realism::Easy, Realism::Paper, Realism::Hard];

    pub fn name(self) -> &'static str {
        match self {
            Realism::Easy => "easy",
            Realism::Paper => "paper",
            Realism::Hard => "hard",
        }
    }

    /// World files written before realism levels existed are easy worlds.
    pub fn of_old_worlds() -> Realism {
        Realism::Easy
    }

    /// The knobs of this level.
    pub fn effects(self) -> Effects {
        match self {
            Realism::Easy => Effects::default(),
            Realism::Paper => Effects {
                smooth_driving: true,
                structure: StructureEffects {
                    wall_shift_max_m: 0.15,
                    wall_shift_share: 0.5,
                    wall_rotation_max_deg: 0.5,
                    missing_walls: 1,
                    extra_partitions: 1,
                    closed_door_share: 0.2,
                    open_door_share: 0.5,
                    unplanned_columns: 2,
                    wall_furniture_per_100m2: 3.0,
                    ceiling_clutter_per_100m2: 4.0,
                },
                glass: GlassEffects { glass_wall_share: 0.15, pass_through_probability: 0.8, mirrors: 1 },
                people: PeopleEffects { walkers: 3, walking_speed_mps: 1.0 },
                lidar: LidarEffects {
                    sweep_distortion: true,
                    range_noise_per_m: 0.001,
                    incidence_noise_m: 0.01,
                    dark_dropout: 0.3,
                    mixed_pixel_probability: 0.5,
                    max_range_m: Some(40.0),
                },
                camera: CameraEffects {
                    exposure_jitter: 0.25,
                    white_balance_jitter: 0.08,
                    vignetting: 0.3,
                    exposure_time_ms: 10.0,
                    noise_scale: 2.0,
                    detailed_textures: 0.6,
                },
                calibration: CalibrationEffects {
                    rotation_max_deg: 0.5,
                    translation_max_m: 0.01,
                    camera_time_offset_ms: 20.0,
                },
                odometry: OdometryEffects {
                    rate_hz: 50.0,
                    scale_error_max: 0.02,
                    heading_drift_max_deg_per_m: 0.5,
                    noise_per_step: 0.02,
                },
            },
            Realism::Hard => Effects {
                smooth_driving: true,
                structure: StructureEffects {
                    wall_shift_max_m: 0.3,
                    wall_shift_share: 0.6,
                    wall_rotation_max_deg: 1.0,
                    missing_walls: 2,
                    extra_partitions: 3,
                    closed_door_share: 0.35,
                    open_door_share: 0.5,
                    unplanned_columns: 4,
                    wall_furniture_per_100m2: 6.0,
                    ceiling_clutter_per_100m2: 8.0,
                },
                glass: GlassEffects { glass_wall_share: 0.3, pass_through_probability: 0.8, mirrors: 2 },
                people: PeopleEffects { walkers: 6, walking_speed_mps: 1.2 },
                lidar: LidarEffects {
                    sweep_distortion: true,
                    range_noise_per_m: 0.002,
                    incidence_noise_m: 0.02,
                    dark_dropout: 0.5,
                    mixed_pixel_probability: 0.8,
                    max_range_m: Some(25.0),
                },
                camera: CameraEffects {
                    exposure_jitter: 0.4,
                    white_balance_jitter: 0.15,
                    vignetting: 0.5,
                    exposure_time_ms: 25.0,
                    noise_scale: 3.0,
                    detailed_textures: 1.0,
                },
                calibration: CalibrationEffects {
                    rotation_max_deg: 1.0,
                    translation_max_m: 0.02,
                    camera_time_offset_ms: 40.0,
                },
                odometry: OdometryEffects {
                    rate_hz: 50.0,
                    scale_error_max: 0.05,
                    heading_drift_max_deg_per_m: 2.0,
                    noise_per_step: 0.05,
                },
            },
        }
    }
}

impl fmt::Display for Realism {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown realism level {0:?} (choose easy, paper or hard)")]
pub struct UnknownRealism(pub String);

impl FromStr for Realism {
    type Err = UnknownRealism;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Realism::ALL.into_iter().find(|r| r.name() == s).ok_or_else(|| UnknownRealism(s.to_owned()))
    }
}

/// Every realism knob. The default turns everything off (the `easy` level).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Effects {
    /// The robot drives as a wheeled robot does: its speed wanders slowly and its turns start
    /// and end gradually, slowing down to turn (`easy` drives jump in speed and turn rate
    /// from one scan to the next).
    pub smooth_driving: bool,
    pub structure: StructureEffects,
    pub glass: GlassEffects,
    pub people: PeopleEffects,
    pub lidar: LidarEffects,
    pub camera: CameraEffects,
    pub calibration: CalibrationEffects,
    pub odometry: OdometryEffects,
}

/// The building as built is not the building as planned (generated buildings only; a user's
/// floorplan gets the ceiling clutter and the unplanned columns).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StructureEffects {
    /// Interior walls stand up to this far off their planned line, metres (on top of the few
    /// centimetres of `easy`).
    pub wall_shift_max_m: f64,
    /// Share of interior walls that are displaced.
    pub wall_shift_share: f64,
    /// Displaced walls are also turned by up to this much about their middle, degrees.
    pub wall_rotation_max_deg: f64,
    /// Planned interior wall pieces that were never built.
    pub missing_walls: usize,
    /// Unplanned partitions beyond the one every generated building has.
    pub extra_partitions: usize,
    /// Share of doorways with a closed door (the robot cannot pass) and, of the rest, with an
    /// open door leaf standing in the room.
    pub closed_door_share: f64,
    pub open_door_share: f64,
    /// Columns that stand in the building but not in the plan.
    pub unplanned_columns: usize,
    /// Cabinets and shelves standing flush against walls (some reaching the ceiling), per 100 m².
    pub wall_furniture_per_100m2: f64,
    /// Ducts, cable trays and hanging lamps under the ceiling, per 100 m².
    pub ceiling_clutter_per_100m2: f64,
}

/// Surfaces a LiDAR does not see as a camera does.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GlassEffects {
    /// Share of interior wall pieces built as glass (planned: the plan has them). The camera
    /// sees through glass; a LiDAR beam returns from it only near normal incidence, otherwise it
    /// goes through with this probability or is lost.
    pub glass_wall_share: f64,
    pub pass_through_probability: f64,
    /// Mirrors on walls (unplanned): both the camera and the LiDAR see the reflected room.
    pub mirrors: usize,
}

/// People walking through the scene during every drive (foreground in the labels).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PeopleEffects {
    pub walkers: usize,
    pub walking_speed_mps: f64,
}

/// A real spinning LiDAR.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarEffects {
    /// The robot moves during the sweep: each point is measured from where the LiDAR was when
    /// it fired, and carries its time (field `time`, seconds after the scan's stamp), as real
    /// drivers give it.
    pub sweep_distortion: bool,
    /// Range noise grows by this std per metre of range...
    pub range_noise_per_m: f64,
    /// ...and by this std (metres) at grazing incidence (scaled by 1 - cos of the angle).
    pub incidence_noise_m: f64,
    /// Probability that a return from the darkest surfaces is lost (falls to 0 at 25 % albedo).
    pub dark_dropout: f64,
    /// Probability that a beam on a depth edge returns a point between the two surfaces.
    pub mixed_pixel_probability: f64,
    /// A shorter range than the sensor's nominal one, metres.
    pub max_range_m: Option<f64>,
}

/// Real cameras.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraEffects {
    /// Auto-exposure wanders: each frame's exposure is off by up to this fraction.
    pub exposure_jitter: f64,
    /// Each drive's white balance is off by up to this fraction per channel.
    pub white_balance_jitter: f64,
    /// Brightness lost in the image corners, as a fraction.
    pub vignetting: f64,
    /// Exposure time: the image blurs by the robot's turn during it, milliseconds.
    pub exposure_time_ms: f64,
    /// Sensor noise is this many times the style's (0 keeps it as it is).
    pub noise_scale: f64,
    /// Posters and stains on walls and clutter in structure's colours, 0 (none) to 1.
    pub detailed_textures: f64,
}

/// The rig as calibrated is not the rig as mounted.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibrationEffects {
    /// Each camera is turned by up to this much from its calibrated mounting, degrees...
    pub rotation_max_deg: f64,
    /// ...and moved by up to this much, metres.
    pub translation_max_m: f64,
    /// Images are stamped this long after the moment they were taken, milliseconds (added to
    /// the sim config's `camera_offset_ms`).
    pub camera_time_offset_ms: f64,
}

/// Wheel odometry, as a wheeled robot's base driver publishes it on `/tf` (odom -> lidar): the
/// true planar motion, integrated with the errors of wheels on a floor.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryEffects {
    /// Samples per second (0: the bag has no odometry, as `easy` bags have none).
    pub rate_hz: f64,
    /// Each drive's distances are off by up to this fraction (a wheel radius slightly wrong).
    pub scale_error_max: f64,
    /// Each drive's heading drifts by up to this much per metre driven (unequal wheels), degrees.
    pub heading_drift_max_deg_per_m: f64,
    /// Random error of each sample's step, as a fraction of the step's length (slip, bumps).
    pub noise_per_step: f64,
}

impl Effects {
    /// Whether every knob is off: the world is exactly an `easy` one.
    pub fn is_easy(&self) -> bool {
        *self == Effects::default()
    }

    /// Refuses knobs outside what the simulation can do.
    pub fn validate(&self) -> Result<(), String> {
        let share = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) { Ok(()) } else { Err(format!("{name} must be in [0, 1], not {v}")) }
        };
        let within = |name: &str, v: f64, max: f64| {
            if (0.0..=max).contains(&v) { Ok(()) } else { Err(format!("{name} must be in [0, {max}], not {v}")) }
        };
        let s = &self.structure;
        within("structure.wall_shift_max_m", s.wall_shift_max_m, 1.0)?;
        share("structure.wall_shift_share", s.wall_shift_share)?;
        within("structure.wall_rotation_max_deg", s.wall_rotation_max_deg, 10.0)?;
        within("structure.missing_walls", s.missing_walls as f64, 20.0)?;
        within("structure.extra_partitions", s.extra_partitions as f64, 20.0)?;
        share("structure.closed_door_share", s.closed_door_share)?;
        share("structure.open_door_share", s.open_door_share)?;
        within("structure.unplanned_columns", s.unplanned_columns as f64, 50.0)?;
        within("structure.wall_furniture_per_100m2", s.wall_furniture_per_100m2, 50.0)?;
        within("structure.ceiling_clutter_per_100m2", s.ceiling_clutter_per_100m2, 50.0)?;
        share("glass.glass_wall_share", self.glass.glass_wall_share)?;
        share("glass.pass_through_probability", self.glass.pass_through_probability)?;
        within("glass.mirrors", self.glass.mirrors as f64, 20.0)?;
        within("people.walkers", self.people.walkers as f64, 50.0)?;
        if self.people.walkers > 0 && !(self.people.walking_speed_mps > 0.0 && self.people.walking_speed_mps <= 3.0) {
            return Err(format!("people.walking_speed_mps must be in (0, 3], not {}", self.people.walking_speed_mps));
        }
        let l = &self.lidar;
        within("lidar.range_noise_per_m", l.range_noise_per_m, 0.05)?;
        within("lidar.incidence_noise_m", l.incidence_noise_m, 0.5)?;
        share("lidar.dark_dropout", l.dark_dropout)?;
        share("lidar.mixed_pixel_probability", l.mixed_pixel_probability)?;
        if let Some(range) = l.max_range_m {
            within("lidar.max_range_m", range, 1000.0)?;
        }
        let c = &self.camera;
        share("camera.exposure_jitter", c.exposure_jitter)?;
        share("camera.white_balance_jitter", c.white_balance_jitter)?;
        share("camera.vignetting", c.vignetting)?;
        within("camera.exposure_time_ms", c.exposure_time_ms, 200.0)?;
        within("camera.noise_scale", c.noise_scale, 20.0)?;
        share("camera.detailed_textures", c.detailed_textures)?;
        within("calibration.rotation_max_deg", self.calibration.rotation_max_deg, 10.0)?;
        within("calibration.translation_max_m", self.calibration.translation_max_m, 0.5)?;
        let o = &self.odometry;
        within("odometry.rate_hz", o.rate_hz, 1000.0)?;
        within("odometry.scale_error_max", o.scale_error_max, 0.5)?;
        within("odometry.heading_drift_max_deg_per_m", o.heading_drift_max_deg_per_m, 30.0)?;
        within("odometry.noise_per_step", o.noise_per_step, 1.0)?;
        let offset = self.calibration.camera_time_offset_ms;
        if !(offset.is_finite() && offset.abs() < 1000.0) {
            return Err(format!("calibration.camera_time_offset_ms must be under 1 s, not {offset}"));
        }
        Ok(())
    }
}

/// Seeds of the effects' random streams: one per effect, derived from the world's seed, so
/// that turning one effect on or off leaves every other draw as it was.
pub fn stream_seed(world_seed: u64, effect: &str) -> u64 {
    let mut h = world_seed ^ 0x5EA1_15A1_0000_0000;
    for b in effect.bytes() {
        h = crate::texture::hash64(h ^ u64::from(b));
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_parse_by_name_and_grow_harder() {
        for level in Realism::ALL {
            assert_eq!(level.name().parse::<Realism>(), Ok(level));
            level.effects().validate().unwrap();
        }
        assert!(Realism::Easy.effects().is_easy());
        assert!("medium".parse::<Realism>().is_err());
        let (paper, hard) = (Realism::Paper.effects(), Realism::Hard.effects());
        assert!(hard.structure.wall_shift_max_m > paper.structure.wall_shift_max_m);
        assert!(hard.lidar.range_noise_per_m > paper.lidar.range_noise_per_m);
        assert!(hard.calibration.rotation_max_deg > paper.calibration.rotation_max_deg);
    }

    #[test]
    fn effects_read_from_json_refuse_unknown_knobs_and_bad_values() {
        let fx: Effects = serde_json::from_str(r#"{"lidar": {"dark_dropout": 0.2}}"#).unwrap();
        assert_eq!(fx.lidar.dark_dropout, 0.2);
        assert!(!fx.is_easy());
        assert!(serde_json::from_str::<Effects>(r#"{"lidar": {"dropout": 0.2}}"#).is_err());
        let bad = Effects { camera: CameraEffects { vignetting: 2.0, ..Default::default() }, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("camera.vignetting"));
    }

    #[test]
    fn each_effect_has_its_own_stream() {
        assert_ne!(stream_seed(1, "walkers"), stream_seed(1, "calibration"));
        assert_ne!(stream_seed(1, "walkers"), stream_seed(2, "walkers"));
        assert_eq!(stream_seed(1, "walkers"), stream_seed(1, "walkers"));
    }
}
