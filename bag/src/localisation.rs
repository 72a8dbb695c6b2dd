//! What a localiser says to ROS 2: its pose with an uncertainty
//! (`geometry_msgs/msg/PoseWithCovarianceStamped`, also what rviz's "2D Pose Estimate" sends on
//! `/initialpose`) and its health (`diagnostic_msgs/msg/DiagnosticArray` on `/diagnostics`).

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::BagError;
use crate::messages::{Header, Pose};

/// `geometry_msgs/msg/PoseWithCovariance`: the covariance is 6x6, row-major, over
/// (x, y, z, rotation about x, about y, about z).
#[derive(Debug, Clone, PartialEq)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: [f64; 36],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        PoseWithCovariance { pose: Pose::default(), covariance: [0.0; 36] }
    }
}

/// `geometry_msgs/msg/PoseWithCovarianceStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseWithCovarianceStamped {
    pub header: Header,
    pub pose: PoseWithCovariance,
}

impl RosMessage for PoseWithCovarianceStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseWithCovarianceStamped";
    const DEFINITION: &'static str = concat!(
        "std_msgs/Header header\nPoseWithCovariance pose\n",
        header_deps!(),
        sep!("geometry_msgs/PoseWithCovariance"),
        "Pose pose\nfloat64[36] covariance\n",
        sep!("geometry_msgs/Pose"),
        pose_msg!(),
        pose_deps!()
    );
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        self.pose.pose.write_cdr(w);
        w.write_f64_array(&self.pose.covariance);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        let header = Header::read_cdr(r)?;
        let pose = Pose::read_cdr(r)?;
        let covariance = r.read_f64_array::<36>("covariance")?;
        Ok(PoseWithCovarianceStamped { header, pose: PoseWithCovariance { pose, covariance } })
    }
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeyValue {
    pub key: String,
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct DiagnosticStatus {
    /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
    pub level: u8,
    pub name: String,
    pub message: String,
    pub hardware_id: String,
    pub values: Vec<KeyValue>,
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;

    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_u8(self.level);
        w.write_string(&self.name);
        w.write_string(&self.message);
        w.write_string(&self.hardware_id);
        w.write_seq_len(self.values.len());
        for value in &self.values {
            w.write_string(&value.key);
            w.write_string(&value.value);
        }
    }

    fn read_cdr(r: &mut CdrReader<'_>) -> Result<DiagnosticStatus, BagError> {
        let level = r.read_u8("level")?;
        let name = r.read_string("name")?;
        let message = r.read_string("message")?;
        let hardware_id = r.read_string("hardware_id")?;
        // Two strings of at least 4 + 1 bytes each.
        let count = r.read_seq_len("values", 10)?;
        let mut values = Vec::with_capacity(count);
        for _ in 0..count {
            values.push(KeyValue { key: r.read_string("key")?, value: r.read_string("value")? });
        }
        Ok(DiagnosticStatus { level, name, message, hardware_id, values })
    }
}

/// `diagnostic_msgs/msg/DiagnosticArray`, what `/diagnostics` carries.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DiagnosticArray {
    pub header: Header,
    pub status: Vec<DiagnosticStatus>,
}

impl RosMessage for DiagnosticArray {
    const TYPE: &'static str = "diagnostic_msgs/msg/DiagnosticArray";
    const DEFINITION: &'static str = concat!(
        "std_msgs/Header header\nDiagnosticStatus[] status\n",
        header_deps!(),
        sep!("diagnostic_msgs/DiagnosticStatus"),
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n",
        "byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n",
        sep!("diagnostic_msgs/KeyValue"),
        "string key\nstring value\n"
    );
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_seq_len(self.status.len());
        for status in &self.status {
            status.write_cdr(w);
        }
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        let header = Header::read_cdr(r)?;
        // A level byte, three strings and a count: at least 1 + 3 * 5 + 4 bytes.
        let count = r.read_seq_len("status", 20)?;
        let mut status = Vec::with_capacity(count);
        for _ in 0..count {
            status.push(DiagnosticStatus::read_cdr(r)?);
        }
        Ok(DiagnosticArray { header, status })
    }
}

impl PoseWithCovarianceStamped {
    pub fn new(
        stamp_ns: u64,
        frame_id: &str,
        target_from_source: &nalgebra::Isometry3<f64>,
        covariance: [f64; 36],
    ) -> PoseWithCovarianceStamped {
        PoseWithCovarianceStamped {
            header: Header { stamp: crate::messages::Time::from_ns(stamp_ns), frame_id: frame_id.into() },
            pose: PoseWithCovariance { pose: Pose::from_isometry(target_from_source), covariance },
        }
    }
}
