//! What planloc draws for viewers (Foxglove, rviz): `visualization_msgs/msg/Marker` for the
//! floorplan as a triangle mesh, and coloured point clouds.

use crate::cdr::{CdrReader, CdrWriter, RosMessage};
use crate::error::BagError;
use crate::messages::{CompressedImage, Header, Point, PointCloud2, PointField, Pose, Vector3};

/// `std_msgs/msg/ColorRGBA`, each channel 0 to 1.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ColorRgba {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

impl ColorRgba {
    fn write_cdr(&self, w: &mut CdrWriter) {
        for channel in [self.r, self.g, self.b, self.a] {
            w.write_f32(channel);
        }
    }

    fn read_cdr(r: &mut CdrReader<'_>) -> Result<ColorRgba, BagError> {
        Ok(ColorRgba { r: r.read_f32("r")?, g: r.read_f32("g")?, b: r.read_f32("b")?, a: r.read_f32("a")? })
    }
}

/// `visualization_msgs/msg/Marker` with the fields planloc draws with. The texture, UV and mesh
/// file fields (ROS 2 Humble's) go on the wire empty, and are skipped when read.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    /// One of the `Marker::*` shapes, e.g. [`Marker::TRIANGLE_LIST`].
    pub marker_type: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Vector3,
    pub color: ColorRgba,
    pub frame_locked: bool,
    /// For a TRIANGLE_LIST: three points a triangle.
    pub points: Vec<Point>,
    /// One a point, or empty for `color` everywhere.
    pub colors: Vec<ColorRgba>,
    pub text: String,
}

impl Marker {
    pub const TRIANGLE_LIST: i32 = 11;
    pub const ADD: i32 = 0;
}

impl RosMessage for Marker {
    const TYPE: &'static str = "visualization_msgs/msg/Marker";
    // Humble's definition as rosbag2 stores it (constants, then the fields, then each type it
    // uses), so tools that check schemas against Humble find the same types.
    const DEFINITION: &'static str = concat!(
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\n",
        "int32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n",
        "int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\nint32 ADD=0\n",
        "int32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n",
        "std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n",
        "geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n",
        "builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n",
        "std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\n",
        "visualization_msgs/UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\n",
        "visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
        header_deps!(),
        sep!("geometry_msgs/Pose"),
        pose_msg!(),
        pose_deps!(),
        sep!("geometry_msgs/Vector3"),
        xyz_msg!(),
        sep!("std_msgs/ColorRGBA"),
        "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n",
        sep!("builtin_interfaces/Duration"),
        time_msg!(),
        sep!("sensor_msgs/CompressedImage"),
        compressed_image_msg!(),
        sep!("visualization_msgs/UVCoordinate"),
        "float32 u\nfloat32 v\n",
        sep!("visualization_msgs/MeshFile"),
        "string filename\nuint8[] data\n"
    );

    fn write_cdr(&self, w: &mut CdrWriter) {
        self.header.write_cdr(w);
        w.write_string(&self.ns);
        w.write_i32(self.id);
        w.write_i32(self.marker_type);
        w.write_i32(self.action);
        self.pose.write_cdr(w);
        self.scale.write_cdr(w);
        self.color.write_cdr(w);
        // lifetime: 0 s, forever.
        w.write_i32(0);
        w.write_u32(0);
        w.write_bool(self.frame_locked);
        w.write_seq_len(self.points.len());
        for p in &self.points {
            p.write_cdr(w);
        }
        w.write_seq_len(self.colors.len());
        for c in &self.colors {
            c.write_cdr(w);
        }
        w.write_string(""); // texture_resource
        CompressedImage::default().write_cdr(w); // texture
        w.write_seq_len(0); // uv_coordinates
        w.write_string(&self.text);
        w.write_string(""); // mesh_resource
        w.write_string(""); // mesh_file: filename, data
        w.write_bytes(&[]);
        w.write_bool(false); // mesh_use_embedded_materials
    }

    fn read_cdr(r: &mut CdrReader<'_>) -> Result<Self, BagError> {
        let header = Header::read_cdr(r)?;
        let ns = r.read_string("ns")?;
        let id = r.read_i32("id")?;
        let marker_type = r.read_i32("type")?;
        let action = r.read_i32("action")?;
        let pose = Pose::read_cdr(r)?;
        let scale = Vector3::read_cdr(r)?;
        let color = ColorRgba::read_cdr(r)?;
        r.read_i32("lifetime.sec")?;
        r.read_u32("lifetime.nanosec")?;
        let frame_locked = r.read_bool("frame_locked")?;
        let count = r.read_seq_len("points", 24)?;
        let points = (0..count).map(|_| Point::read_cdr(r)).collect::<Result<_, _>>()?;
        let count = r.read_seq_len("colors", 16)?;
        let colors = (0..count).map(|_| ColorRgba::read_cdr(r)).collect::<Result<_, _>>()?;
        r.read_string("texture_resource")?;
        CompressedImage::read_cdr(r)?;
        let count = r.read_seq_len("uv_coordinates", 8)?;
        for _ in 0..count {
            r.read_f32("u")?;
            r.read_f32("v")?;
        }
        let text = r.read_string("text")?;
        r.read_string("mesh_resource")?;
        r.read_string("mesh_file.filename")?;
        r.read_bytes("mesh_file.data")?;
        r.read_bool("mesh_use_embedded_materials")?;
        Ok(Marker { header, ns, id, marker_type, action, pose, scale, color, frame_locked, points, colors, text })
    }
}

impl PointCloud2 {
    /// An unorganised cloud of float32 x, y, z and a packed `rgb` (what rviz and Foxglove colour
    /// points by), little endian. Panics if `points` and `colors` differ in length, or past
    /// u32::MAX / 16 points.
    pub fn from_xyz_rgb(header: Header, points: &[[f32; 3]], colors: &[[u8; 3]]) -> PointCloud2 {
        assert_eq!(points.len(), colors.len(), "one colour a point");
        let mut data = Vec::with_capacity(points.len() * 16);
        for (p, [r, g, b]) in points.iter().zip(colors) {
            for v in p {
                data.extend_from_slice(&v.to_le_bytes());
            }
            // PCL's packing: 0x00RRGGBB in a float32's bytes.
            let rgb = (u32::from(*r) << 16) | (u32::from(*g) << 8) | u32::from(*b);
            data.extend_from_slice(&rgb.to_le_bytes());
        }
        let width = u32::try_from(points.len()).expect("PointCloud2 holds at most u32::MAX points");
        let row_step = width.checked_mul(16).expect("PointCloud2 rows hold at most u32::MAX bytes");
        let field =
            |name: &str, offset| PointField { name: name.into(), offset, datatype: PointField::FLOAT32, count: 1 };
        PointCloud2 {
            header,
            height: 1,
            width,
            fields: vec![field("x", 0), field("y", 4), field("z", 8), field("rgb", 12)],
            is_bigendian: false,
            point_step: 16,
            row_step,
            data,
            is_dense: points.iter().flatten().all(|v| v.is_finite()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{decode, encode};

    #[test]
    fn a_marker_and_a_coloured_cloud_round_trip() {
        let marker = Marker {
            header: Header { stamp: crate::Time { sec: 3, nanosec: 7 }, frame_id: "map".into() },
            ns: "floorplan".into(),
            id: 2,
            marker_type: Marker::TRIANGLE_LIST,
            scale: Vector3 { x: 1.0, y: 1.0, z: 1.0 },
            color: ColorRgba { r: 0.5, g: 0.25, b: 1.0, a: 0.5 },
            points: vec![Point { x: 1.0, y: 2.0, z: 3.0 }, Point { x: -1.0, y: 0.5, z: 0.0 }, Point::default()],
            colors: vec![ColorRgba::default(); 3],
            text: "plan".into(),
            ..Marker::default()
        };
        let bytes = encode(&marker);
        assert_eq!(decode::<Marker>(&bytes).unwrap(), marker);
        // Every strict prefix is missing a field.
        for cut in 4..bytes.len() {
            assert!(decode::<Marker>(&bytes[..cut]).is_err(), "a marker cut to {cut} bytes decoded");
        }
        let cloud = PointCloud2::from_xyz_rgb(
            Header::default(),
            &[[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]],
            &[[255, 0, 0], [0, 128, 255]],
        );
        assert_eq!(cloud.read_xyz().unwrap(), [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        let rgb_at = |i: usize| u32::from_le_bytes(cloud.data[i * 16 + 12..i * 16 + 16].try_into().unwrap());
        assert_eq!((rgb_at(0), rgb_at(1)), (0xff0000, 0x0080ff));
    }
}
