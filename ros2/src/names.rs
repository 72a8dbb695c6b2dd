//! How rmw_zenoh names things: topic keys, DDS type names, type hashes and liveliness tokens.

use planloc_config::RosDistro;

/// The DDS name of a ROS 2 type, as rmw_zenoh puts it in keys:
/// `sensor_msgs/msg/Image` -> `sensor_msgs::msg::dds_::Image_`. `None` for a name that is not
/// `package/msg/Type`.
pub fn dds_type_name(ros_type: &str) -> Option<String> {
    let mut parts = ros_type.split('/');
    let (Some(package), Some(kind), Some(name), None) = (parts.next(), parts.next(), parts.next(), parts.next()) else {
        return None;
    };
    let valid = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    (valid(package) && valid(kind) && valid(name)).then(|| format!("{package}::{kind}::dds_::{name}_"))
}

/// The ROS 2 name of a DDS type name (the inverse of [`dds_type_name`]).
pub fn ros_type_name(dds_type: &str) -> Option<String> {
    let mut parts = dds_type.split("::");
    let (Some(package), Some(kind), Some("dds_"), Some(name), None) =
        (parts.next(), parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return None;
    };
    let name = name.strip_suffix('_')?;
    (!package.is_empty() && !kind.is_empty() && !name.is_empty()).then(|| format!("{package}/{kind}/{name}"))
}

/// The type hash rmw_zenoh puts in keys for `ros_type`: Jazzy's RIHS01 hash of the type
/// description, or Humble's placeholder. `None` where planloc does not know the type's hash
/// (subscriptions then match any hash).
pub fn type_hash(distro: RosDistro, ros_type: &str) -> Option<&'static str> {
    match distro {
        RosDistro::Humble => Some("TypeHashNotSupported"),
        // RIHS01 hashes of ROS 2 Jazzy's definitions (the same as Rolling's for these types), as
        // Python's rosbags computes them (`Typestore.hash_rihs01`); the test
        // `type_hashes_match_rosbags` checks each one against it.
        RosDistro::Jazzy => JAZZY_TYPE_HASHES.iter().find(|(name, _)| *name == ros_type).map(|(_, hash)| *hash),
    }
}

/// The types planloc reads or writes live, with their Jazzy hashes.
pub const JAZZY_TYPE_HASHES: &[(&str, &str)] = &[
    ("sensor_msgs/msg/PointCloud2", "RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"),
    ("sensor_msgs/msg/Image", "RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47"),
    ("sensor_msgs/msg/CompressedImage", "RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a"),
    ("sensor_msgs/msg/CameraInfo", "RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275"),
    ("tf2_msgs/msg/TFMessage", "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"),
    ("geometry_msgs/msg/PoseStamped", "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"),
    (
        "geometry_msgs/msg/PoseWithCovarianceStamped",
        "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
    ),
    ("diagnostic_msgs/msg/DiagnosticArray", "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"),
];

/// The Zenoh key of a topic: `<domain>/<topic without its leading '/'>/<dds type>/<hash>`.
/// `hash` may be `*` (any) in a subscription.
pub fn topic_key(domain_id: u32, topic: &str, ros_type: &str, hash: &str) -> Option<String> {
    let topic = topic.strip_prefix('/').unwrap_or(topic).trim_end_matches('/');
    let dds = dds_type_name(ros_type)?;
    (!topic.is_empty()).then(|| format!("{domain_id}/{topic}/{dds}/{hash}"))
}

/// Splits a data key into (domain, topic with its leading '/', ROS type, hash); `None` for a key
/// of another shape.
pub fn parse_topic_key(key: &str) -> Option<(u32, String, String, String)> {
    let (domain, rest) = key.split_once('/')?;
    let domain = domain.parse().ok()?;
    let (rest, hash) = rest.rsplit_once('/')?;
    let (topic, dds) = rest.rsplit_once('/')?;
    let ros_type = ros_type_name(dds)?;
    (!topic.is_empty()).then(|| (domain, format!("/{topic}"), ros_type, hash.to_owned()))
}

/// What a liveliness token announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    Node,
    Publisher,
    Subscription,
}

impl EntityKind {
    fn code(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// A name inside a token: one chunk, so its `/` become `%` (and an empty one is `%`).
fn mangle(name: &str) -> String {
    if name.is_empty() { "%".into() } else { name.replace('/', "%") }
}

/// The QoS of a default ROS 2 publisher or subscription (reliable, volatile, keep last 10) in
/// rmw_zenoh's token encoding, where defaults are left empty.
const DEFAULT_QOS: &str = "::,10:,:,:,,";

/// The liveliness token of a node, or of a publisher or subscription `(topic, ROS type, hash)` of
/// it: `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/%/<namespace>/<node>[/<topic>/<type>/<hash>/<qos>]`.
pub fn liveliness_token(
    domain_id: u32,
    session_zid: &str,
    node_id: u32,
    entity_id: u32,
    kind: EntityKind,
    node_name: &str,
    topic: Option<(&str, &str, &str)>,
) -> Option<String> {
    let mut token =
        format!("@ros2_lv/{domain_id}/{session_zid}/{node_id}/{entity_id}/{}/%/%/{}", kind.code(), mangle(node_name));
    if let Some((topic, ros_type, hash)) = topic {
        let topic = if topic.starts_with('/') { topic.to_owned() } else { format!("/{topic}") };
        token.push_str(&format!("/{}/{}/{hash}/{DEFAULT_QOS}", mangle(&topic), dds_type_name(ros_type)?));
    }
    Some(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn type_names_map_both_ways() {
        assert_eq!(dds_type_name("sensor_msgs/msg/PointCloud2").unwrap(), "sensor_msgs::msg::dds_::PointCloud2_");
        assert_eq!(ros_type_name("tf2_msgs::msg::dds_::TFMessage_").unwrap(), "tf2_msgs/msg/TFMessage");
        assert_eq!(dds_type_name("PointCloud2"), None);
        assert_eq!(dds_type_name("a/b/c/d"), None);
        assert_eq!(ros_type_name("sensor_msgs::msg::Image"), None);
    }

    #[test]
    fn keys_are_rmw_zenohs() {
        let hash = type_hash(RosDistro::Jazzy, "sensor_msgs/msg/PointCloud2").unwrap();
        let key = topic_key(0, "/ouster/points", "sensor_msgs/msg/PointCloud2", hash).unwrap();
        assert_eq!(
            key,
            "0/ouster/points/sensor_msgs::msg::dds_::PointCloud2_/\
             RIHS01_9198cabf7da3796ae6fe19c4cb3bdd3525492988c70522628af5daa124bae2b5"
        );
        let (domain, topic, ros_type, parsed_hash) = parse_topic_key(&key).unwrap();
        assert_eq!(
            (domain, topic.as_str(), ros_type.as_str(), parsed_hash.as_str()),
            (0, "/ouster/points", "sensor_msgs/msg/PointCloud2", hash)
        );
        assert_eq!(parse_topic_key("0/points"), None);
        assert_eq!(type_hash(RosDistro::Humble, "sensor_msgs/msg/Image"), Some("TypeHashNotSupported"));
        assert_eq!(type_hash(RosDistro::Jazzy, "std_msgs/msg/String"), None);
    }

    #[test]
    fn tokens_mangle_names_into_one_chunk() {
        let token = liveliness_token(
            3,
            "abc123",
            0,
            7,
            EntityKind::Publisher,
            "planloc",
            Some(("/planloc/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", "RIHS01_x")),
        )
        .unwrap();
        assert_eq!(
            token,
            "@ros2_lv/3/abc123/0/7/MP/%/%/planloc/%planloc%pose/\
             geometry_msgs::msg::dds_::PoseWithCovarianceStamped_/RIHS01_x/::,10:,:,:,,"
        );
        let node = liveliness_token(0, "abc123", 0, 0, EntityKind::Node, "planloc", None).unwrap();
        assert_eq!(node, "@ros2_lv/0/abc123/0/0/NN/%/%/planloc");
    }
}
