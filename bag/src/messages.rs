//! The ROS 2 messages planloc records, field for field as ROS 2 Humble and Jazzy define them,
//! so that their CDR matches what ROS 2 nodes publish byte for byte.
//!
//! Each type's `DEFINITION` is its `.msg` text (comments dropped, constants and defaults kept)
//! followed by every nested type, depth first, each after a line of 80 `=` and `MSG: pkg/Type`,
//! which is how rosbag2's MCAP storage writes `ros2msg` schemas.

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::{BagError, ImageProblem, PointCloudProblem};

// The .msg texts, as macros because `concat!` only takes literals.
macro_rules! sep {
    ($name:literal) => {
        concat!(
            "\n",
            "================================================================================\n",
            "MSG: ",
            $name,
            "\n"
        )
    };
}
macro_rules! time_msg {
    () => {
        "int32 sec\nuint32 nanosec\n"
    };
}
macro_rules! header_msg {
    () => {
        "builtin_interfaces/Time stamp\nstring frame_id\n"
    };
}
macro_rules! header_deps {
    () => {
        concat!(sep!("std_msgs/Header"), header_msg!(), sep!("builtin_interfaces/Time"), time_msg!())
    };
}
macro_rules! point_field_msg {
    () => {
        "uint8 INT8 = 1\n\
         uint8 UINT8 = 2\n\
         uint8 INT16 = 3\n\
         uint8 UINT16 = 4\n\
         uint8 INT32 = 5\n\
         uint8 UINT32 = 6\n\
         uint8 FLOAT32 = 7\n\
         uint8 FLOAT64 = 8\n\
         string name\n\
         uint32 offset\n\
         uint8 datatype\n\
         uint32 count\n"
    };
}
macro_rules! point_cloud2_msg {
    () => {
        "std_msgs/Header header\n\
         uint32 height\n\
         uint32 width\n\
         PointField[] fields\n\
         bool is_bigendian\n\
         uint32 point_step\n\
         uint32 row_step\n\
         uint8[] data\n\
         bool is_dense\n"
    };
}
macro_rules! image_msg {
    () => {
        "std_msgs/Header header\n\
         uint32 height\n\
         uint32 width\n\
         string encoding\n\
         uint8 is_bigendian\n\
         uint32 step\n\
         uint8[] data\n"
    };
}
macro_rules! compressed_image_msg {
    () => {
        "std_msgs/Header header\nstring format\nuint8[] data\n"
    };
}
macro_rules! roi_msg {
    () => {
        "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
    };
}
macro_rules! camera_info_msg {
    () => {
        "std_msgs/Header header\n\
         uint32 height\n\
         uint32 width\n\
         string distortion_model\n\
         float64[] d\n\
         float64[9] k\n\
         float64[9] r\n\
         float64[12] p\n\
         uint32 binning_x\n\
         uint32 binning_y\n\
         RegionOfInterest roi\n"
    };
}
macro_rules! xyz_msg {
    () => {
        "float64 x\nfloat64 y\nfloat64 z\n"
    };
}
macro_rules! quaternion_msg {
    () => {
        "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
    };
}
macro_rules! pose_msg {
    () => {
        "Point position\nQuaternion orientation\n"
    };
}
macro_rules! pose_deps {
    () => {
        concat!(sep!("geometry_msgs/Point"), xyz_msg!(), sep!("geometry_msgs/Quaternion"), quaternion_msg!())
    };
}
macro_rules! transform_msg {
    () => {
        "Vector3 translation\nQuaternion rotation\n"
    };
}
macro_rules! transform_deps {
    () => {
        concat!(sep!("geometry_msgs/Vector3"), xyz_msg!(), sep!("geometry_msgs/Quaternion"), quaternion_msg!())
    };
}
macro_rules! transform_stamped_msg {
    () => {
        "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    };
}
macro_rules! transform_stamped_deps {
    () => {
        concat!(header_deps!(), sep!("geometry_msgs/Transform"), transform_msg!(), transform_deps!())
    };
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// ROS 2 keeps seconds in an i32, so times after 2038-01-19 saturate at `i32::MAX` s.
    pub fn from_ns(ns: u64) -> Time {
        Time { sec: i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX), nanosec: (ns % 1_000_000_000) as u32 }
    }

    /// Nanoseconds since the epoch; times before it saturate at 0.
    pub fn to_ns(&self) -> u64 {
        let ns = i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec);
        u64::try_from(ns).unwrap_or(0)
    }
}

impl RosMessage for Time {
    const TYPE: &'static str = "builtin_interfaces/msg/Time";
    const DEFINITION: &'static str = time_msg!();
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_i32(self.sec);
        w.write_u32(self.nanosec);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Time { sec: r.read_i32("sec")?, nanosec: r.read_u32("nanosec")? })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

impl RosMessage for Header {
    const TYPE: &'static str = "std_msgs/msg/Header";
    const DEFINITION: &'static str = concat!(header_msg!(), sep!("builtin_interfaces/Time"), time_msg!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.stamp.write_cdr(w);
        w.write_string(&self.frame_id);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Header { stamp: Time::read_cdr(r)?, frame_id: r.read_string("frame_id")? })
    }
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct PointField {
    pub name: String,
    pub offset: u32,
    pub datatype: u8,
    pub count: u32,
}

impl PointField {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;

    /// The ROS name of a datatype constant, for error messages.
    pub fn datatype_name(datatype: u8) -> &'static str {
        match datatype {
            Self::INT8 => "INT8",
            Self::UINT8 => "UINT8",
            Self::INT16 => "INT16",
            Self::UINT16 => "UINT16",
            Self::INT32 => "INT32",
            Self::UINT32 => "UINT32",
            Self::FLOAT32 => "FLOAT32",
            Self::FLOAT64 => "FLOAT64",
            _ => "unknown",
        }
    }

    fn float32(name: &str, offset: u32) -> PointField {
        PointField { name: name.to_string(), offset, datatype: Self::FLOAT32, count: 1 }
    }
}

impl RosMessage for PointField {
    const TYPE: &'static str = "sensor_msgs/msg/PointField";
    const DEFINITION: &'static str = point_field_msg!();
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_string(&self.name);
        w.write_u32(self.offset);
        w.write_u8(self.datatype);
        w.write_u32(self.count);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(PointField {
            name: r.read_string("name")?,
            offset: r.read_u32("offset")?,
            datatype: r.read_u8("datatype")?,
            count: r.read_u32("count")?,
        })
    }
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct PointCloud2 {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

impl PointCloud2 {
    /// An unorganised cloud (height 1) of float32 x, y, z at offsets 0, 4, 8, little endian.
    /// Panics past u32::MAX / 12 points (a 4 GiB row), which ROS 2 could not carry either.
    pub fn from_xyz(header: Header, points: &[[f32; 3]]) -> PointCloud2 {
        let mut data = Vec::with_capacity(points.len() * 12);
        for p in points {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
        }
        // A cloud too big for u32 cannot be published over ROS 2 either.
        let width = u32::try_from(points.len()).expect("PointCloud2 holds at most u32::MAX points");
        let row_step = width.checked_mul(12).expect("PointCloud2 rows hold at most u32::MAX bytes");
        PointCloud2 {
            header,
            height: 1,
            width,
            fields: vec![PointField::float32("x", 0), PointField::float32("y", 4), PointField::float32("z", 8)],
            is_bigendian: false,
            point_step: 12,
            row_step,
            data,
            is_dense: points.iter().flatten().all(|v| v.is_finite()),
        }
    }

    /// Offset and size (4 or 8 bytes) of the float field `name`, or why it cannot be read.
    fn float_field(&self, name: &'static str) -> Result<(u32, u8), PointCloudProblem> {
        let Some(field) = self.fields.iter().find(|f| f.name == name) else {
            let available: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
            return Err(PointCloudProblem::MissingField { field: name, available: available.join(", ") });
        };
        match field.datatype {
            PointField::FLOAT32 => Ok((field.offset, 4)),
            PointField::FLOAT64 => Ok((field.offset, 8)),
            datatype => Err(PointCloudProblem::FieldNotFloat {
                field: name,
                datatype,
                datatype_name: PointField::datatype_name(datatype),
            }),
        }
    }

    /// The finite x, y, z of every point, whatever the field order, offsets, extra fields,
    /// float32 or float64 coordinates (Ouster, Velodyne, Hesai and Livox drivers' layouts) and
    /// endianness; points with a NaN or infinite coordinate are skipped (an organised cloud's
    /// beams without a return). float64 coordinates come back as f32: 18 µm at 300 m.
    pub fn read_xyz(&self) -> Result<Vec<[f32; 3]>, BagError> {
        let (points, _) = self.read_inner(None).map_err(|problem| BagError::PointCloud { at: None, problem })?;
        Ok(points)
    }

    /// [`PointCloud2::read_xyz`], with each point's time in seconds after the header's stamp
    /// where the cloud carries one: `time` (float seconds after the stamp: Velodyne), `t`
    /// (uint32 nanoseconds after it: Ouster) or `timestamp` (float64 absolute seconds, Hesai, or
    /// nanoseconds, Livox). `None` without such a field, or when a time lies more than a second
    /// from the stamp (a field this reader does not understand must not bend the scan).
    #[allow(clippy::type_complexity)]
    pub fn read_xyz_times(&self) -> Result<(Vec<[f32; 3]>, Option<Vec<f32>>), BagError> {
        let time = self.time_field();
        let (points, times) = self.read_inner(time).map_err(|problem| BagError::PointCloud { at: None, problem })?;
        let usable = time.is_some() && times.iter().all(|t| t.abs() <= 1.0);
        Ok((points, usable.then(|| times.into_iter().map(|t| t as f32).collect())))
    }

    /// Where each point's time is and how to read it.
    fn time_field(&self) -> Option<TimeField> {
        let find = |name: &str| self.fields.iter().find(|f| f.name == name);
        let (field, unit) =
            if let Some(f) = find("time").filter(|f| matches!(f.datatype, PointField::FLOAT32 | PointField::FLOAT64)) {
                (f, TimeUnit::SecondsAfterStamp)
            } else if let Some(f) = find("t").filter(|f| f.datatype == PointField::UINT32) {
                (f, TimeUnit::NanosecondsAfterStamp)
            } else if let Some(f) = find("timestamp").filter(|f| f.datatype == PointField::FLOAT64) {
                (f, TimeUnit::Absolute)
            } else {
                return None;
            };
        let size = if field.datatype == PointField::FLOAT32 || field.datatype == PointField::UINT32 { 4 } else { 8 };
        (u64::from(field.offset) + size <= u64::from(self.point_step)).then_some(TimeField {
            offset: field.offset,
            datatype: field.datatype,
            unit,
        })
    }

    /// The points (and their times, seconds after the stamp, where `time` is given; otherwise
    /// empty).
    fn read_inner(&self, time: Option<TimeField>) -> Result<(Vec<[f32; 3]>, Vec<f64>), PointCloudProblem> {
        let fields = [self.float_field("x")?, self.float_field("y")?, self.float_field("z")?];
        let (needed, field) = fields
            .iter()
            .zip(["x", "y", "z"])
            .map(|(&(o, size), name)| (u64::from(o) + u64::from(size), name))
            .max()
            .unwrap_or((0, "x"));
        if u64::from(self.point_step) < needed {
            return Err(PointCloudProblem::PointStepTooSmall {
                point_step: self.point_step,
                needed,
                field: field.to_string(),
            });
        }
        let row_bytes = u64::from(self.width) * u64::from(self.point_step);
        if row_bytes > u64::from(self.row_step) {
            return Err(PointCloudProblem::RowStepTooSmall {
                width: self.width,
                point_step: self.point_step,
                row_step: self.row_step,
                row_bytes,
            });
        }
        if self.width == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let needed_data = u64::from(self.height) * u64::from(self.row_step);
        let truncated = PointCloudProblem::DataTruncated {
            data_len: self.data.len(),
            height: self.height,
            row_step: self.row_step,
            needed: needed_data,
        };
        if (self.data.len() as u64) < needed_data {
            return Err(truncated);
        }
        // All sizes below are bounded by data.len(), so they fit in usize.
        let (point_step, row_step) = (self.point_step as usize, self.row_step as usize);
        let read_float = |at: usize, size: u8| -> Option<f32> {
            if size == 8 {
                let bytes: [u8; 8] = self.data.get(at..at + 8)?.try_into().ok()?;
                let value = if self.is_bigendian { f64::from_be_bytes(bytes) } else { f64::from_le_bytes(bytes) };
                return Some(value as f32);
            }
            let bytes: [u8; 4] = self.data.get(at..at + 4)?.try_into().ok()?;
            Some(if self.is_bigendian { f32::from_be_bytes(bytes) } else { f32::from_le_bytes(bytes) })
        };
        let stamp_s = self.header.stamp.to_ns() as f64 * 1e-9;
        let read_time = |at: usize, field: &TimeField| -> Option<f64> {
            let bytes = |n: usize| self.data.get(at..at + n);
            let raw = match field.datatype {
                PointField::UINT32 => {
                    let b: [u8; 4] = bytes(4)?.try_into().ok()?;
                    f64::from(if self.is_bigendian { u32::from_be_bytes(b) } else { u32::from_le_bytes(b) })
                }
                PointField::FLOAT32 => {
                    let b: [u8; 4] = bytes(4)?.try_into().ok()?;
                    f64::from(if self.is_bigendian { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) })
                }
                _ => {
                    let b: [u8; 8] = bytes(8)?.try_into().ok()?;
                    if self.is_bigendian { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) }
                }
            };
            Some(match field.unit {
                TimeUnit::SecondsAfterStamp => raw,
                TimeUnit::NanosecondsAfterStamp => raw * 1e-9,
                // Nanoseconds since the epoch are above 1e15; seconds are not.
                TimeUnit::Absolute if raw > 1e15 => raw * 1e-9 - stamp_s,
                TimeUnit::Absolute => raw - stamp_s,
            })
        };
        let mut points = Vec::with_capacity(self.width as usize * self.height as usize);
        let mut times = Vec::with_capacity(if time.is_some() { points.capacity() } else { 0 });
        for row in 0..self.height as usize {
            for col in 0..self.width as usize {
                let base = row * row_step + col * point_step;
                let mut p = [0f32; 3];
                for (v, (offset, size)) in p.iter_mut().zip(fields) {
                    *v = read_float(base + offset as usize, size).ok_or_else(|| truncated.clone())?;
                }
                if p.iter().all(|v| v.is_finite()) {
                    points.push(p);
                    if let Some(field) = &time {
                        let t = read_time(base + field.offset as usize, field).ok_or_else(|| truncated.clone())?;
                        times.push(if t.is_finite() { t } else { f64::INFINITY });
                    }
                }
            }
        }
        Ok((points, times))
    }
}

/// A per-point time field of a LiDAR driver's cloud.
#[derive(Debug, Clone, Copy)]
struct TimeField {
    offset: u32,
    datatype: u8,
    unit: TimeUnit,
}

#[derive(Debug, Clone, Copy)]
enum TimeUnit {
    SecondsAfterStamp,
    NanosecondsAfterStamp,
    /// Since the epoch, in seconds or nanoseconds.
    Absolute,
}

impl RosMessage for PointCloud2 {
    const TYPE: &'static str = "sensor_msgs/msg/PointCloud2";
    const DEFINITION: &'static str =
        concat!(point_cloud2_msg!(), header_deps!(), sep!("sensor_msgs/PointField"), point_field_msg!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_seq_len(self.fields.len());
        for f in &self.fields {
            f.write_cdr(w);
        }
        w.write_bool(self.is_bigendian);
        w.write_u32(self.point_step);
        w.write_u32(self.row_step);
        w.write_bytes(&self.data);
        w.write_bool(self.is_dense);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        let header = Header::read_cdr(r)?;
        let height = r.read_u32("height")?;
        let width = r.read_u32("width")?;
        // A PointField is at least a 4-byte string length, offset, datatype and count.
        let n_fields = r.read_seq_len("fields", 13)?;
        let mut fields = Vec::with_capacity(n_fields);
        for _ in 0..n_fields {
            fields.push(PointField::read_cdr(r)?);
        }
        Ok(PointCloud2 {
            header,
            height,
            width,
            fields,
            is_bigendian: r.read_bool("is_bigendian")?,
            point_step: r.read_u32("point_step")?,
            row_step: r.read_u32("row_step")?,
            data: r.read_bytes("data")?,
            is_dense: r.read_bool("is_dense")?,
        })
    }
}

/// `sensor_msgs/msg/Image`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct Image {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    pub data: Vec<u8>,
}

impl Image {
    /// Tightly packed RGB, 3 bytes a pixel, rows top to bottom.
    pub fn rgb8(header: Header, width: u32, height: u32, rgb: Vec<u8>) -> Result<Image, BagError> {
        Image::packed(header, width, height, "rgb8", 3, rgb)
    }

    /// Tightly packed grey, 1 byte a pixel, rows top to bottom.
    pub fn mono8(header: Header, width: u32, height: u32, grey: Vec<u8>) -> Result<Image, BagError> {
        Image::packed(header, width, height, "mono8", 1, grey)
    }

    fn packed(
        header: Header,
        width: u32,
        height: u32,
        encoding: &'static str,
        channels: u32,
        data: Vec<u8>,
    ) -> Result<Image, BagError> {
        let step = u64::from(width) * u64::from(channels);
        let expected = step * u64::from(height);
        let wrong = || BagError::Image {
            at: None,
            problem: ImageProblem::WrongPixelCount { encoding, width, height, expected, data_len: data.len() },
        };
        let step = u32::try_from(step).map_err(|_| wrong())?;
        if data.len() as u64 != expected {
            return Err(wrong());
        }
        Ok(Image { header, height, width, encoding: encoding.to_string(), is_bigendian: 0, step, data })
    }

    /// Tightly packed RGB from rgb8, bgr8 or mono8 (grey copied to all three channels),
    /// dropping any row padding that `step` declares.
    pub fn to_rgb8(&self) -> Result<(u32, u32, Vec<u8>), BagError> {
        self.to_rgb8_inner().map_err(|problem| BagError::Image { at: None, problem })
    }

    fn to_rgb8_inner(&self) -> Result<(u32, u32, Vec<u8>), ImageProblem> {
        let channels: u64 = match self.encoding.as_str() {
            "rgb8" | "bgr8" => 3,
            "mono8" => 1,
            _ => {
                return Err(ImageProblem::UnsupportedEncoding { encoding: self.encoding.clone() });
            }
        };
        let min_step = u64::from(self.width) * channels;
        if u64::from(self.step) < min_step {
            return Err(ImageProblem::StepTooSmall {
                encoding: self.encoding.clone(),
                width: self.width,
                height: self.height,
                step: self.step,
                min_step,
            });
        }
        let needed = u64::from(self.step) * u64::from(self.height);
        if (self.data.len() as u64) < needed {
            return Err(ImageProblem::DataTooShort {
                encoding: self.encoding.clone(),
                width: self.width,
                height: self.height,
                step: self.step,
                needed,
                data_len: self.data.len(),
            });
        }
        // Bounded by data.len() above, so these fit in usize.
        let (step, row_len) = (self.step as usize, min_step as usize);
        let mut rgb = Vec::with_capacity(self.width as usize * self.height as usize * 3);
        for row in self.data.chunks_exact(step.max(1)).take(self.height as usize) {
            let row = &row[..row_len];
            match self.encoding.as_str() {
                "rgb8" => rgb.extend_from_slice(row),
                "bgr8" => {
                    for px in row.chunks_exact(3) {
                        rgb.extend_from_slice(&[px[2], px[1], px[0]]);
                    }
                }
                _ => {
                    for &g in row {
                        rgb.extend_from_slice(&[g, g, g]);
                    }
                }
            }
        }
        Ok((self.width, self.height, rgb))
    }
}

impl RosMessage for Image {
    const TYPE: &'static str = "sensor_msgs/msg/Image";
    const DEFINITION: &'static str = concat!(image_msg!(), header_deps!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_string(&self.encoding);
        w.write_u8(self.is_bigendian);
        w.write_u32(self.step);
        w.write_bytes(&self.data);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Image {
            header: Header::read_cdr(r)?,
            height: r.read_u32("height")?,
            width: r.read_u32("width")?,
            encoding: r.read_string("encoding")?,
            is_bigendian: r.read_u8("is_bigendian")?,
            step: r.read_u32("step")?,
            data: r.read_bytes("data")?,
        })
    }
}

/// `sensor_msgs/msg/CompressedImage`: `format` is e.g. "jpeg" or "png".
#[derive(Debug, Clone, Default, PartialEq, Eq, Hash)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

impl RosMessage for CompressedImage {
    const TYPE: &'static str = "sensor_msgs/msg/CompressedImage";
    const DEFINITION: &'static str = concat!(compressed_image_msg!(), header_deps!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_string(&self.format);
        w.write_bytes(&self.data);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(CompressedImage {
            header: Header::read_cdr(r)?,
            format: r.read_string("format")?,
            data: r.read_bytes("data")?,
        })
    }
}

/// `sensor_msgs/msg/RegionOfInterest`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

impl RosMessage for RegionOfInterest {
    const TYPE: &'static str = "sensor_msgs/msg/RegionOfInterest";
    const DEFINITION: &'static str = roi_msg!();
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_u32(self.x_offset);
        w.write_u32(self.y_offset);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_bool(self.do_rectify);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(RegionOfInterest {
            x_offset: r.read_u32("x_offset")?,
            y_offset: r.read_u32("y_offset")?,
            height: r.read_u32("height")?,
            width: r.read_u32("width")?,
            do_rectify: r.read_bool("do_rectify")?,
        })
    }
}

/// `sensor_msgs/msg/CameraInfo`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}

impl RosMessage for CameraInfo {
    const TYPE: &'static str = "sensor_msgs/msg/CameraInfo";
    const DEFINITION: &'static str =
        concat!(camera_info_msg!(), header_deps!(), sep!("sensor_msgs/RegionOfInterest"), roi_msg!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_u32(self.height);
        w.write_u32(self.width);
        w.write_string(&self.distortion_model);
        w.write_f64_seq(&self.d);
        w.write_f64_array(&self.k);
        w.write_f64_array(&self.r);
        w.write_f64_array(&self.p);
        w.write_u32(self.binning_x);
        w.write_u32(self.binning_y);
        self.roi.write_cdr(w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(CameraInfo {
            header: Header::read_cdr(r)?,
            height: r.read_u32("height")?,
            width: r.read_u32("width")?,
            distortion_model: r.read_string("distortion_model")?,
            d: r.read_f64_seq("d")?,
            k: r.read_f64_array("k")?,
            r: r.read_f64_array("r")?,
            p: r.read_f64_array("p")?,
            binning_x: r.read_u32("binning_x")?,
            binning_y: r.read_u32("binning_y")?,
            roi: RegionOfInterest::read_cdr(r)?,
        })
    }
}

/// Three float64 fields x, y, z: `Vector3` and `Point` share this layout.
macro_rules! xyz_type {
    ($name:ident, $ros:literal, $doc:literal) => {
        #[doc = $doc]
        #[derive(Debug, Clone, Copy, Default, PartialEq)]
        pub struct $name {
            pub x: f64,
            pub y: f64,
            pub z: f64,
        }

        impl RosMessage for $name {
            const TYPE: &'static str = $ros;
            const DEFINITION: &'static str = xyz_msg!();
            fn write_cdr(&self, w: &mut CdrWriter) {
                w.write_f64(self.x);
                w.write_f64(self.y);
                w.write_f64(self.z);
            }
            fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
                Ok($name { x: r.read_f64("x")?, y: r.read_f64("y")?, z: r.read_f64("z")? })
            }
        }
    };
}

xyz_type!(Vector3, "geometry_msgs/msg/Vector3", "`geometry_msgs/msg/Vector3`.");
xyz_type!(Point, "geometry_msgs/msg/Point", "`geometry_msgs/msg/Point`.");

/// `geometry_msgs/msg/Quaternion`; the default is the identity rotation, as in ROS 2.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

impl RosMessage for Quaternion {
    const TYPE: &'static str = "geometry_msgs/msg/Quaternion";
    const DEFINITION: &'static str = quaternion_msg!();
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_f64(self.x);
        w.write_f64(self.y);
        w.write_f64(self.z);
        w.write_f64(self.w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Quaternion { x: r.read_f64("x")?, y: r.read_f64("y")?, z: r.read_f64("z")?, w: r.read_f64("w")? })
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

impl RosMessage for Pose {
    const TYPE: &'static str = "geometry_msgs/msg/Pose";
    const DEFINITION: &'static str = concat!(pose_msg!(), pose_deps!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.position.write_cdr(w);
        self.orientation.write_cdr(w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Pose { position: Point::read_cdr(r)?, orientation: Quaternion::read_cdr(r)? })
    }
}

/// `geometry_msgs/msg/Transform`.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

impl RosMessage for Transform {
    const TYPE: &'static str = "geometry_msgs/msg/Transform";
    const DEFINITION: &'static str = concat!(transform_msg!(), transform_deps!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.translation.write_cdr(w);
        self.rotation.write_cdr(w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(Transform { translation: Vector3::read_cdr(r)?, rotation: Quaternion::read_cdr(r)? })
    }
}

/// `geometry_msgs/msg/TransformStamped`: `header.frame_id` is the parent frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

impl RosMessage for TransformStamped {
    const TYPE: &'static str = "geometry_msgs/msg/TransformStamped";
    const DEFINITION: &'static str = concat!(transform_stamped_msg!(), transform_stamped_deps!());
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_string(&self.child_frame_id);
        self.transform.write_cdr(w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(TransformStamped {
            header: Header::read_cdr(r)?,
            child_frame_id: r.read_string("child_frame_id")?,
            transform: Transform::read_cdr(r)?,
        })
    }
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

impl RosMessage for PoseStamped {
    const TYPE: &'static str = "geometry_msgs/msg/PoseStamped";
    const DEFINITION: &'static str = concat!(
        "std_msgs/Header header\nPose pose\n",
        header_deps!(),
        sep!("geometry_msgs/Pose"),
        pose_msg!(),
        pose_deps!()
    );
    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        self.pose.write_cdr(w);
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        Ok(PoseStamped { header: Header::read_cdr(r)?, pose: Pose::read_cdr(r)? })
    }
}

/// `tf2_msgs/msg/TFMessage`, what `/tf` and `/tf_static` carry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}

impl RosMessage for TFMessage {
    const TYPE: &'static str = "tf2_msgs/msg/TFMessage";
    const DEFINITION: &'static str = concat!(
        "geometry_msgs/TransformStamped[] transforms\n",
        sep!("geometry_msgs/TransformStamped"),
        transform_stamped_msg!(),
        transform_stamped_deps!()
    );
    fn write_cdr(&self, w: &mut CdrWriter) {
        w.write_seq_len(self.transforms.len());
        for t in &self.transforms {
            t.write_cdr(w);
        }
    }
    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        // Header (8 + 4), child_frame_id (4) and the 7 float64 of the transform.
        let count = r.read_seq_len("transforms", 72)?;
        let mut transforms = Vec::with_capacity(count);
        for _ in 0..count {
            transforms.push(TransformStamped::read_cdr(r)?);
        }
        Ok(TFMessage { transforms })
    }
}
