//! The fleet: its name and how nodes reach each other over Zenoh.

use crate::{Problem, ResolvePaths, Validate, require_file, resolve};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Shared by every node of one fleet.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FleetConfig {
    /// Fleet name: the second chunk of every key (`planloc/<name>/...`). A-Z a-z 0-9 _ - .
    pub name: String,
    pub zenoh: ZenohConfig,
}

impl Default for FleetConfig {
    fn default() -> Self {
        FleetConfig { name: "default".into(), zenoh: ZenohConfig::default() }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Nodes talk to each other directly (one machine, or a small LAN).
    Peer,
    /// Nodes talk through routers (`planloc router`) listed in `connect`.
    Client,
    /// This node routes for clients and other routers (`planloc router`'s mode).
    Router,
}

/// How this node joins the Zenoh network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// `peer` (default), `client` (needs router endpoints in `connect`) or `router`.
    pub mode: ZenohMode,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447` (peers and routers; a client does not
    /// listen). Default: an ephemeral loopback port, so nothing is reachable from other machines
    /// unless you say so.
    pub listen: Vec<String>,
    /// Endpoints (peers or routers) to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting finds peers on the LAN by itself. Off: peers are named explicitly.
    pub multicast_scouting: bool,
    /// Mutual TLS for `tls/` endpoints; leave out for plain TCP on loopback.
    pub tls: Option<TlsConfig>,
    /// Zenoh access-control rules (a JSON5 file holding Zenoh's `access_control` object, e.g.
    /// ops/config/acl-cloud.json5), matched against peers' certificate names: with mutual TLS
    /// only. Leave out to allow every peer everything.
    pub access_control: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            mode: ZenohMode::Peer,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: Vec::new(),
            multicast_scouting: false,
            tls: None,
            access_control: None,
        }
    }
}

/// Certificates for `tls/` endpoints (PEM files).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The fleet's certificate authority: peers whose certificates it did not sign are refused.
    pub root_ca_certificate: PathBuf,
    /// This node's certificate, signed by the fleet CA.
    pub certificate: PathBuf,
    /// This node's private key.
    pub private_key: PathBuf,
    /// Require the other side to present a certificate too (mutual TLS). Default true.
    #[serde(default = "yes")]
    pub mutual: bool,
}

fn yes() -> bool {
    true
}

impl Validate for FleetConfig {
    fn validate(&self) -> Result<(), Problem> {
        planloc_protocol::keys::validate_name("fleet", &self.name)
            .map_err(|e| Problem::new("fleet.name", e.to_string()))?;
        let z = &self.zenoh;
        for (key, endpoints) in [("fleet.zenoh.listen", &z.listen), ("fleet.zenoh.connect", &z.connect)] {
            for endpoint in endpoints {
                validate_endpoint(endpoint).map_err(|reason| Problem::new(key, reason))?;
            }
        }
        if z.mode == ZenohMode::Client && z.connect.is_empty() {
            return Err(Problem::new("fleet.zenoh.connect", "is empty, but client mode needs at least one router"));
        }
        // A client listens nowhere: its `listen` list is not used.
        let listen: &[String] = if z.mode == ZenohMode::Client { &[] } else { &z.listen };
        let uses_tls = listen.iter().chain(&z.connect).any(|e| e.starts_with("tls/"));
        match &z.tls {
            Some(tls) => {
                require_file("fleet.zenoh.tls.root_ca_certificate", &tls.root_ca_certificate)?;
                require_file("fleet.zenoh.tls.certificate", &tls.certificate)?;
                require_file("fleet.zenoh.tls.private_key", &tls.private_key)?;
            }
            None if uses_tls => {
                return Err(Problem::new("fleet.zenoh.tls", "is missing, but a tls/ endpoint is configured"));
            }
            None => {}
        }
        if let Some(rules) = &z.access_control {
            require_file("fleet.zenoh.access_control", rules)?;
            // The rules name peers by their certificates: a peer without one (plain TCP, TLS
            // that does not ask for the client's certificate) would be anonymous, and the rules
            // could not hold it.
            match &z.tls {
                None => {
                    return Err(Problem::new(
                        "fleet.zenoh.access_control",
                        "names peers by their certificates: it needs fleet.zenoh.tls",
                    ));
                }
                Some(tls) if !tls.mutual => {
                    return Err(Problem::new(
                        "fleet.zenoh.tls.mutual",
                        "is false, but access_control needs every peer's certificate (mutual TLS)",
                    ));
                }
                Some(_) => {}
            }
            if let Some(plain) = listen.iter().chain(&z.connect).find(|e| !e.starts_with("tls/")) {
                return Err(Problem::new(
                    "fleet.zenoh",
                    format!("endpoint {plain} is not tls/: with access_control every endpoint must be mutual TLS"),
                ));
            }
        }
        Ok(())
    }
}

impl ResolvePaths for FleetConfig {
    fn resolve_paths(&mut self, base_dir: &Path) {
        if let Some(tls) = &mut self.zenoh.tls {
            resolve(&mut tls.root_ca_certificate, base_dir);
            resolve(&mut tls.certificate, base_dir);
            resolve(&mut tls.private_key, base_dir);
        }
        if let Some(rules) = &mut self.zenoh.access_control {
            resolve(rules, base_dir);
        }
    }
}

/// `tcp/HOST:PORT` or `tls/HOST:PORT`, the transports this build of planloc carries.
fn validate_endpoint(endpoint: &str) -> Result<(), String> {
    let (proto, address) =
        endpoint.split_once('/').ok_or_else(|| format!("endpoint {endpoint:?} must look like tcp/127.0.0.1:7447"))?;
    if proto != "tcp" && proto != "tls" {
        return Err(format!("endpoint {endpoint:?}: transport {proto:?} is not supported (tcp or tls)"));
    }
    let address = address.split('#').next().unwrap_or_default();
    let (host, port) = address.rsplit_once(':').ok_or_else(|| format!("endpoint {endpoint:?} has no :PORT"))?;
    if host.is_empty() || port.parse::<u16>().is_err() {
        return Err(format!("endpoint {endpoint:?}: host or port is not valid"));
    }
    Ok(())
}
