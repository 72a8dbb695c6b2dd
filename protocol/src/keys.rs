//! Zenoh key expressions: every key planloc uses, built and parsed in one place.
//!
//! All keys live under `planloc/<fleet>/` (DESIGN section 4):
//!
//! | key | put by |
//! |---|---|
//! | `env/<floorplan>/robot/<robot>/pseudolabel/<seq>` | edge |
//! | `robot/<robot>/ack` | cloud |
//! | `robot/<robot>/status` | edge |
//! | `robot/<robot>/alive` (liveliness token) | edge |
//! | `model/manifest` | cloud (also a queryable) |
//! | `model/weights/<version>` | cloud queryable |

use crate::floorplan::FloorplanId;
use std::fmt;

pub const ROOT: &str = "planloc";

/// A parsed planloc key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key {
    Pseudolabel { fleet: String, floorplan: FloorplanId, robot: String, seq: u64 },
    Ack { fleet: String, robot: String },
    Status { fleet: String, robot: String },
    Alive { fleet: String, robot: String },
    Manifest { fleet: String },
    Weights { fleet: String, version: u64 },
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("{kind} name {given:?} must be 1 to 64 characters of A-Z a-z 0-9 _ - .")]
    BadName { kind: &'static str, given: String },
    #[error("key {key:?} is not a planloc key ({reason})")]
    NotPlanloc { key: String, reason: &'static str },
}

/// Checks a fleet or robot name: it becomes one chunk of a key, so no `/`, `*`, `$`, `?` or `#`.
pub fn validate_name(kind: &'static str, name: &str) -> Result<(), KeyError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
        && name != "."
        && name != "..";
    if ok { Ok(()) } else { Err(KeyError::BadName { kind, given: name.chars().take(80).collect() }) }
}

impl Key {
    /// Parses a concrete key (no wildcards) and checks every chunk.
    pub fn parse(key: &str) -> Result<Key, KeyError> {
        let not = |reason| KeyError::NotPlanloc { key: key.chars().take(200).collect(), reason };
        let chunks: Vec<&str> = key.split('/').collect();
        let (root, fleet, rest) = match chunks.as_slice() {
            [root, fleet, rest @ ..] => (*root, *fleet, rest),
            _ => return Err(not("too few chunks")),
        };
        if root != ROOT {
            return Err(not("it does not start with planloc/"));
        }
        validate_name("fleet", fleet)?;
        let fleet = fleet.to_owned();
        let robot_name = |robot: &str| validate_name("robot", robot).map(|_| robot.to_owned());
        match rest {
            ["env", floorplan, "robot", robot, "pseudolabel", seq] => Ok(Key::Pseudolabel {
                fleet,
                floorplan: FloorplanId::parse(floorplan).map_err(|_| not("bad floorplan id"))?,
                robot: robot_name(robot)?,
                seq: parse_number(seq).ok_or_else(|| not("seq is not a number"))?,
            }),
            ["robot", robot, "ack"] => Ok(Key::Ack { fleet, robot: robot_name(robot)? }),
            ["robot", robot, "status"] => Ok(Key::Status { fleet, robot: robot_name(robot)? }),
            ["robot", robot, "alive"] => Ok(Key::Alive { fleet, robot: robot_name(robot)? }),
            ["model", "manifest"] => Ok(Key::Manifest { fleet }),
            ["model", "weights", version] => Ok(Key::Weights {
                fleet,
                version: parse_number(version).ok_or_else(|| not("version is not a number"))?,
            }),
            _ => Err(not("unknown key shape")),
        }
    }
}

fn parse_number(chunk: &str) -> Option<u64> {
    // Only plain decimal digits: "+1" or " 1" would make two spellings of one key.
    if chunk.is_empty() || !chunk.bytes().all(|b| b.is_ascii_digit()) || (chunk.len() > 1 && chunk.starts_with('0')) {
        return None;
    }
    chunk.parse().ok()
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Key::Pseudolabel { fleet, floorplan, robot, seq } => {
                write!(f, "{ROOT}/{fleet}/env/{floorplan}/robot/{robot}/pseudolabel/{seq}")
            }
            Key::Ack { fleet, robot } => write!(f, "{ROOT}/{fleet}/robot/{robot}/ack"),
            Key::Status { fleet, robot } => write!(f, "{ROOT}/{fleet}/robot/{robot}/status"),
            Key::Alive { fleet, robot } => write!(f, "{ROOT}/{fleet}/robot/{robot}/alive"),
            Key::Manifest { fleet } => write!(f, "{ROOT}/{fleet}/model/manifest"),
            Key::Weights { fleet, version } => write!(f, "{ROOT}/{fleet}/model/weights/{version}"),
        }
    }
}

/// Selector for every pseudolabel frame of the fleet (the cloud's ingest subscription).
pub fn all_pseudolabels(fleet: &str) -> String {
    format!("{ROOT}/{fleet}/env/*/robot/*/pseudolabel/*")
}

/// Selector for every robot's status.
pub fn all_status(fleet: &str) -> String {
    format!("{ROOT}/{fleet}/robot/*/status")
}

/// Selector for every robot's liveliness token.
pub fn all_alive(fleet: &str) -> String {
    format!("{ROOT}/{fleet}/robot/*/alive")
}

/// Selector the cloud's weights queryable declares.
pub fn all_weights(fleet: &str) -> String {
    format!("{ROOT}/{fleet}/model/weights/*")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_key() -> Vec<Key> {
        let fleet = "warehouse-7".to_string();
        let robot = "rover_1".to_string();
        vec![
            Key::Pseudolabel {
                fleet: fleet.clone(),
                floorplan: FloorplanId::from_mesh_bytes(b"plan"),
                robot: robot.clone(),
                seq: 42,
            },
            Key::Ack { fleet: fleet.clone(), robot: robot.clone() },
            Key::Status { fleet: fleet.clone(), robot: robot.clone() },
            Key::Alive { fleet: fleet.clone(), robot },
            Key::Manifest { fleet: fleet.clone() },
            Key::Weights { fleet, version: 7 },
        ]
    }

    #[test]
    fn every_key_parses_back_to_itself() {
        for key in every_key() {
            let text = key.to_string();
            assert!(text.starts_with("planloc/warehouse-7/"));
            assert_eq!(Key::parse(&text), Ok(key), "{text}");
        }
    }

    #[test]
    fn the_pseudolabel_key_has_the_design_layout() {
        let floorplan = FloorplanId::from_mesh_bytes(b"plan");
        let key = Key::Pseudolabel { fleet: "f".into(), floorplan: floorplan.clone(), robot: "r".into(), seq: 3 };
        assert_eq!(key.to_string(), format!("planloc/f/env/{floorplan}/robot/r/pseudolabel/3"));
    }

    #[test]
    fn malformed_keys_are_refused() {
        for bad in [
            "",
            "planloc",
            "other/f/model/manifest",
            "planloc/f/model/weights/x",
            "planloc/f/model/weights/007",
            "planloc/f/model/weights/+7",
            "planloc/f/model/manifest/extra",
            "planloc/f/robot/r*/ack",
            "planloc/f/env/abc/robot/r/pseudolabel/1",
            "planloc//robot/r/ack",
        ] {
            assert!(Key::parse(bad).is_err(), "{bad:?} was accepted");
        }
    }

    #[test]
    fn names_with_key_syntax_are_refused() {
        for bad in ["", "a/b", "a*", "$x", "a?b", "..", &"x".repeat(65)] {
            assert!(validate_name("robot", bad).is_err(), "{bad:?}");
        }
        assert!(validate_name("robot", "rover-1.west_2").is_ok());
    }
}
