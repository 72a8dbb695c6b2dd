//! The robot's static tf tree (`/tf_static`): each transform says where a child frame sits in
//! its parent, and each frame has at most one parent. The transform between two frames is the
//! chain through the tree, any number of hops, as tf2 computes it. A frame with two parents, a
//! cycle, and two frames with no path between them are errors that name the frames.

use nalgebra::Isometry3;
use planloc_bag::messages::TransformStamped;
use planloc_protocol::{compose, relative};
use std::collections::BTreeMap;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TfError {
    #[error("frame {child:?} has two parents in the tf tree: {first:?} and {second:?}")]
    TwoParents { child: String, first: String, second: String },
    #[error("the tf transform {parent:?} -> {child:?} is not a rigid transform")]
    NotRigid { parent: String, child: String },
    #[error("the tf tree has a cycle through frame {frame:?}")]
    Cycle { frame: String },
    #[error("no tf path from frame {from:?} to frame {to:?} (frames in the tree: {known})")]
    NoPath { from: String, to: String, known: String },
}

/// The static transforms, each child frame with its parent and `parent_from_child`.
#[derive(Debug, Clone, Default)]
pub struct StaticTree {
    parent_of: BTreeMap<String, (String, Isometry3<f64>)>,
}

impl StaticTree {
    /// The tree of `transforms` (a transform repeated with the same parent replaces the older).
    pub fn new(transforms: &[TransformStamped]) -> Result<StaticTree, TfError> {
        let mut parent_of: BTreeMap<String, (String, Isometry3<f64>)> = BTreeMap::new();
        for tf in transforms {
            let (parent, child) = (&tf.header.frame_id, &tf.child_frame_id);
            let parent_from_child = tf
                .transform
                .to_isometry()
                .ok_or_else(|| TfError::NotRigid { parent: parent.clone(), child: child.clone() })?;
            if let Some((first, _)) = parent_of.get(child).filter(|(first, _)| first != parent) {
                return Err(TfError::TwoParents { child: child.clone(), first: first.clone(), second: parent.clone() });
            }
            parent_of.insert(child.clone(), (parent.clone(), parent_from_child));
        }
        let tree = StaticTree { parent_of };
        for frame in tree.parent_of.keys() {
            tree.root_from(frame)?;
        }
        Ok(tree)
    }

    /// The root of `frame`'s tree and `root_from_frame`; a frame the tree does not hold is its
    /// own root.
    fn root_from<'a>(&'a self, frame: &'a str) -> Result<(&'a str, Isometry3<f64>), TfError> {
        let (mut at, mut root_from_frame) = (frame, Isometry3::identity());
        // Each step goes one frame up; more steps than frames is a cycle.
        for _ in 0..=self.parent_of.len() {
            let Some((parent, parent_from_at)) = self.parent_of.get(at) else { return Ok((at, root_from_frame)) };
            root_from_frame = compose(parent_from_at, &root_from_frame);
            at = parent;
        }
        Err(TfError::Cycle { frame: frame.to_owned() })
    }

    /// Where frame `to` sits in frame `from` (`from_from_to`), e.g.
    /// `lidar_from_camera = tree.transform("os_lidar", "camera_color_optical_frame")`.
    pub fn transform(&self, from: &str, to: &str) -> Result<Isometry3<f64>, TfError> {
        let (from_root, root_from_from) = self.root_from(from)?;
        let (to_root, root_from_to) = self.root_from(to)?;
        if from_root != to_root {
            let mut known: Vec<&str> = self.parent_of.iter().flat_map(|(c, (p, _))| [c.as_str(), p.as_str()]).collect();
            known.sort_unstable();
            known.dedup();
            return Err(TfError::NoPath { from: from.to_owned(), to: to.to_owned(), known: known.join(", ") });
        }
        Ok(relative(&root_from_from, &root_from_to))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use planloc_bag::messages::{Header, Transform};

    fn tf(parent: &str, child: &str, parent_from_child: Isometry3<f64>) -> TransformStamped {
        TransformStamped {
            header: Header { frame_id: parent.into(), ..Header::default() },
            child_frame_id: child.into(),
            transform: Transform::from_isometry(&parent_from_child),
        }
    }

    fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
    }

    #[test]
    fn a_chain_of_hops_composes_both_ways_and_through_a_common_ancestor() {
        // base_link -> os_lidar, and base_link -> camera_link -> camera_color_optical_frame.
        let base_from_lidar = pose(0.1, 0.0, 0.5, 0.3);
        let base_from_link = pose(0.2, 0.05, 0.4, -0.2);
        let link_from_optical = pose(0.0, 0.01, 0.0, 1.2);
        let tree = StaticTree::new(&[
            tf("base_link", "os_lidar", base_from_lidar),
            tf("base_link", "camera_link", base_from_link),
            tf("camera_link", "camera_color_optical_frame", link_from_optical),
        ])
        .unwrap();
        let expected = base_from_lidar.inverse() * base_from_link * link_from_optical;
        let lidar_from_optical = tree.transform("os_lidar", "camera_color_optical_frame").unwrap();
        assert!((lidar_from_optical.to_homogeneous() - expected.to_homogeneous()).norm() < 1e-12);
        let back = tree.transform("camera_color_optical_frame", "os_lidar").unwrap();
        assert!((back.to_homogeneous() - expected.inverse().to_homogeneous()).norm() < 1e-12);
        // The last hop alone is not the answer (what the reader took before).
        assert!((lidar_from_optical.to_homogeneous() - link_from_optical.to_homogeneous()).norm() > 0.1);
        assert_eq!(tree.transform("os_lidar", "os_lidar").unwrap(), Isometry3::identity());
    }

    #[test]
    fn two_parents_a_cycle_and_no_path_are_errors_naming_the_frames() {
        let one = pose(1.0, 0.0, 0.0, 0.0);
        let err = StaticTree::new(&[tf("a", "b", one), tf("c", "b", one)]).unwrap_err();
        assert_eq!(err, TfError::TwoParents { child: "b".into(), first: "a".into(), second: "c".into() });
        let err = StaticTree::new(&[tf("a", "b", one), tf("b", "c", one), tf("c", "a", one)]).unwrap_err();
        assert!(matches!(err, TfError::Cycle { .. }), "{err}");
        let tree = StaticTree::new(&[tf("base_link", "os_lidar", one), tf("odom", "camera", one)]).unwrap();
        let err = tree.transform("os_lidar", "camera").unwrap_err().to_string();
        assert!(err.contains("\"os_lidar\"") && err.contains("\"camera\"") && err.contains("base_link"), "{err}");
        let err = tree.transform("os_lidar", "nowhere").unwrap_err().to_string();
        assert!(err.contains("nowhere"), "{err}");
    }
}
